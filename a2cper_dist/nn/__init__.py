"""The networks: the attention actor and critic (the reference form), the learner's stacked form, the workers'
numpy form, the compiled update, building them for an env, and the losses."""
