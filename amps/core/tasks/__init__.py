"""The tasks a learner is taught: the cup table (cup.py) and its Gymnasium environment (gym.py)."""
