*** Settings ***
Documentation       pinnbot's automated workflow, the paper's "assistant" run end to end:
...                 train a PINN from a few inputs (link lengths, the line, epochs, λ), check its
...                 metrics against the paper, deploy it, then place objects one after another and
...                 verify that the closed loop (camera → perception → PINN IK → joints) brings the
...                 end effector onto each. The per-stage latency and the training plots go into
...                 the log; ``${SUMMARY_PATH}`` gets the summary.
...
...                 Run against a stack started by ``make up`` or ``docker compose up``:
...                 ``robot --rpa --outputdir out/rpa rpa/pipeline.robot``; change an input with
...                 ``--variable EPOCHS:2000`` or a file with ``--variablefile rpa/inputs/paper.yaml``.
...                 Another robot of the stack: ``--variable ROBOT_ID:arm1`` (its link lengths then come
...                 from its description, ``GET /robots``, unless L1 and L2 are given).
...                 Any arm from its URDF (a stack started with that robot, ``make up ROBOTS="ur=arm.urdf:tool0"``):
...                 ``--variable URDF:arm.urdf --variable TIP:tool0 --variable ROBOT_ID:ur``: the same tasks, with
...                 the spatial PINN trained for that arm, checked on its own held-out poses, and the objects
...                 placed within its reach.
Library             PinnbotLibrary/    base_url=${BASE_URL}    api_token=${API_TOKEN}
Suite Setup         Prepare The Run
Suite Teardown      Write Summary    ${SUMMARY_PATH}    robot_id=${ROBOT_ID}


*** Variables ***
# The gateway. The token is needed when the gateway was started with PINNBOT_API_TOKEN.
${BASE_URL}             http://127.0.0.1:8080
${API_TOKEN}            ${EMPTY}
${ROBOT_ID}             arm0

# The assistant's inputs: the arm's link lengths (m; empty: the robot's own, from its description), the line y = SLOPE·x + INTERCEPT for x in
# [X_MIN, X_MAX] (m), the training set, epochs and the physics weight λ. Defaults: the paper's
# (LEARNING_RATE empty: the pinn service's default).
${L1}                   ${EMPTY}
${L2}                   ${EMPTY}
${DATASET}              line
${SLOPE}                0.5
${INTERCEPT}            0.2
${X_MIN}                -0.3
${X_MAX}                0.6
${N_TRAIN}              30
${N_EVAL}               100
${EPOCHS}               10000
${LAMBDA}               0.6
${LEARNING_RATE}        ${NONE}
${SEED}                 0

# What the trained model must reach on the untrained part of the line (the paper's PINN:
# accuracy 96.2 %, RMSE 0.85°).
${MIN_ACCURACY_PCT}     96.2
${MAX_RMSE_DEG}         0.85

# A user's arm (empty: the paper's planar arm): its URDF file and tip link; the spatial PINN's
# training steps and time budget (s); held-out poses of its own the model must solve (share).
${URDF}                 ${EMPTY}
${TIP}                  ${EMPTY}
${SPATIAL_STEPS}        5000
${SPATIAL_SECONDS}      120
${SPATIAL_HIDDEN}       256
${SPATIAL_LAYERS}       3
${SPATIAL_HEADS}        8
${HELD_OUT}             200
${MIN_SOLVED}           0.99
${ARC_M}                0.1

# The objects: PLACEMENTS of them, equidistant along the line (POSITION_MARGIN in from each end),
# one after another; each is reached when the end effector is within TOLERANCE (m) of it and
# stays there for HOLD. The loop sees only what the end-effector camera sees (about ±0.17 m
# around it on the table), so wherever two stops are more than MAX_STEP (m) apart, waypoint
# objects are placed between them.
${PLACEMENTS}           10
${POSITION_MARGIN}      0.0
${MAX_STEP}             0.12
${TOLERANCE}            0.002
${HOLD}                 0.25 s
${REACH_TIMEOUT}        30 s

${READY_TIMEOUT}        3 min
${TRAIN_TIMEOUT}        10 min
${DEMO_DIR}             out/demo
${SUMMARY_PATH}         ${DEMO_DIR}/summary.json


*** Tasks ***
Train A Model From The Assistant's Inputs
    [Documentation]    Submits the training job and follows its progress into the log.
    IF    $URDF
        ${job_id}=    Start Urdf Training    ${URDF}    tip=${TIP}    robot_id=${ROBOT_ID}
        ...    steps=${SPATIAL_STEPS}    time_budget_s=${SPATIAL_SECONDS}    hidden=${SPATIAL_HIDDEN}
        ...    layers=${SPATIAL_LAYERS}    heads=${SPATIAL_HEADS}    seed=${SEED}
    ELSE
        ${job_id}=    Start Training
        ...    l1=${L1}    l2=${L2}    dataset=${DATASET}
        ...    slope=${SLOPE}    intercept=${INTERCEPT}    x_min=${X_MIN}    x_max=${X_MAX}
        ...    n_train=${N_TRAIN}    n_eval=${N_EVAL}
        ...    epochs=${EPOCHS}    physics_weight=${LAMBDA}    learning_rate=${LEARNING_RATE}    seed=${SEED}
        ...    robot_id=${ROBOT_ID}
    END
    ${job}=    Wait Until Training Finishes    ${job_id}    timeout=${TRAIN_TIMEOUT}
    Should Be Equal    ${job}[status]    succeeded

Check The Model Against The Paper
    [Documentation]    The untrained part of the line must meet the paper's accuracy and RMSE;
    ...    a URDF arm's model must solve the arm's own held-out poses.
    IF    $URDF
        Model Should Solve Held Out Poses    ${URDF}    tip=${TIP}    count=${HELD_OUT}    minimum=${MIN_SOLVED}
        ...    robot_id=${ROBOT_ID}
    ELSE
        Metric Should Be At Least    accuracy_pct    ${MIN_ACCURACY_PCT}
        Metric Should Be At Most    rmse_deg    ${MAX_RMSE_DEG}
    END
    Log Training Plots    save_dir=${DEMO_DIR}

Deploy The Model
    [Documentation]    From here on the trained model serves the loop and /infer.
    Deploy Model    robot_id=${ROBOT_ID}
    Deployed Model Should Be    robot_id=${ROBOT_ID}

Reach Objects One After Another
    [Documentation]    Every placement is tried; the task fails if any object was not reached.
    IF    $URDF
        @{positions}=    Positions Within Reach    ${PLACEMENTS}    robot_id=${ROBOT_ID}    spread=${ARC_M}
    ELSE
        @{positions}=    Positions Along Line    ${PLACEMENTS}
        ...    slope=${SLOPE}    intercept=${INTERCEPT}    x_min=${X_MIN}    x_max=${X_MAX}
        ...    margin=${POSITION_MARGIN}
    END
    @{route}=    Route From End Effector    ${positions}    max_step=${MAX_STEP}    robot_id=${ROBOT_ID}
    FOR    ${position}    IN    @{route}
        Run Keyword And Continue On Failure    Reach Object At    ${position}
    END
    All Placed Objects Should Be Reached    minimum=${PLACEMENTS}

Report The Loop's Latency
    [Documentation]    Per-stage p50/p99 (ms) of the loop, as a table and a chart.
    ${latency}=    Log Latency Table    robot_id=${ROBOT_ID}    save_dir=${DEMO_DIR}
    Latency Should Include Stage    end_to_end    ${latency}


*** Keywords ***
Prepare The Run
    [Documentation]    Waits for the gateway; L1 and L2 left empty become the robot's own link lengths.
    Wait Until Gateway Is Ready    timeout=${READY_TIMEOUT}
    IF    $URDF    RETURN
    ${lengths}=    Link Lengths Of Robot    ${ROBOT_ID}    ${L1}    ${L2}
    Set Suite Variable    ${L1}    ${lengths}[0]
    Set Suite Variable    ${L2}    ${lengths}[1]

Reach Object At
    [Documentation]    Places an object, waits until the arm reaches it, and removes it again.
    [Arguments]    ${position}
    ${object_id}=    Place Object    ${position}    robot_id=${ROBOT_ID}
    TRY
        Wait Until Arm Reaches Object    ${object_id}
        ...    tolerance=${TOLERANCE}    timeout=${REACH_TIMEOUT}    hold=${HOLD}    robot_id=${ROBOT_ID}
    FINALLY
        Remove Object    ${object_id}    robot_id=${ROBOT_ID}
    END
