"""Training code for sipose's networks; torch is optional (the `train` extra), data handling is not."""
