"""The research tools: the paper's experiment runner, its report, the SB3 reference, the generated doc tables."""
