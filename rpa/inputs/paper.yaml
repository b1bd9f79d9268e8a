# The assistant's inputs as a variables file: robot --rpa --variablefile rpa/inputs/paper.yaml ...
# Same names as the Variables section of rpa/pipeline.robot (these are its defaults: the paper's).
L1: 0.5                 # link 1 (m)
L2: 0.4                 # link 2 (m)
DATASET: line
SLOPE: 0.5              # the line y = SLOPE * x + INTERCEPT ...
INTERCEPT: 0.2
X_MIN: -0.3             # ... for x in [X_MIN, X_MAX] (m)
X_MAX: 0.6
N_TRAIN: 30
N_EVAL: 100
EPOCHS: 10000
LAMBDA: 0.6             # physics weight
MIN_ACCURACY_PCT: 96.2  # on the untrained part of the line
MAX_RMSE_DEG: 0.85
PLACEMENTS: 4
TOLERANCE: 0.002        # m
