"""The kinds of job the worker runs; each is executed by one function of the service layer."""

GENERATE_EPISODES = "generate_episodes"  # server.services.generation.execute_generation
TRAIN_BLOCKER = "train_blocker"  # server.services.blockers.execute_blocker_training
TRAIN_RUN = "train_run"  # server.services.runs.execute_run
DEMO = "demo"  # server.services.demo.execute_demo

ALL: tuple[str, ...] = (GENERATE_EPISODES, TRAIN_BLOCKER, TRAIN_RUN, DEMO)
