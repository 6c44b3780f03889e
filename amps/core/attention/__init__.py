"""Where the learner's belief that the teacher watches comes from: the schedules of true attention
(schedules.py) and the noisy sensor that perceives it (sensor.py)."""
