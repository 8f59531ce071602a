"""The distributed runtime: the driver, the backends (Ray or in-process), the actor shells, the data loops,
supervision, the env worker and the learner, and what crosses between them."""
