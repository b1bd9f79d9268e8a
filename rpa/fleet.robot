*** Settings ***
Documentation       The train → deploy → reach flow of ``pipeline.robot`` for every robot of the stack:
...                 the robots are those ``GET /robots`` lists (the gateway's and every one that
...                 describes itself). For each planar arm, a PINN is trained for its own link lengths
...                 (from its description), deployed for it, and the arm reaches objects placed one
...                 after another along the paper's line scaled to its reach. A spatial arm is listed
...                 and skipped (its model is trained with ``{kind: urdf}``, outside this flow).
...
...                 ``robot --rpa --outputdir out/rpa-fleet rpa/fleet.robot`` against ``make up ROBOTS="..."``.
Library             PinnbotLibrary/    base_url=${BASE_URL}    api_token=${API_TOKEN}
Suite Setup         Wait Until Gateway Is Ready    timeout=${READY_TIMEOUT}


*** Variables ***
${BASE_URL}             http://127.0.0.1:8080
${API_TOKEN}            ${EMPTY}
# Training of each robot's model (on the paper's line, scaled to the arm's reach).
${EPOCHS}               1000
${LAMBDA}               0.6
${N_TRAIN}              30
${N_EVAL}               100
${SLOPE}                0.5
${INTERCEPT}            0.2
${X_MIN}                0.1
${X_MAX}                0.6
# Objects per robot, one after another, and what reaching one means.
${PLACEMENTS}           3
${MAX_STEP}             0.12
${TOLERANCE}            0.002
${HOLD}                 0.25 s
${REACH_TIMEOUT}        30 s
${READY_TIMEOUT}        3 min
${TRAIN_TIMEOUT}        10 min


*** Tasks ***
Train, Deploy And Reach For Every Robot
    [Documentation]    Every robot is tried; the task fails if any robot's flow failed.
    @{robots}=    Robot Ids
    Should Not Be Empty    ${robots}    GET /robots lists no robot
    FOR    ${robot}    IN    @{robots}
        Run Keyword And Continue On Failure    Train, Deploy And Reach    ${robot}
    END


*** Keywords ***
Train, Deploy And Reach
    [Arguments]    ${robot}
    ${description}=    Robot Description    ${robot}
    IF    '${description}[arm]' != 'planar2r'
        Log    robot ${robot} is a ${description}[arm]: skipped (a spatial model trains with {kind: urdf})    WARN
        RETURN
    END
    ${l1}    ${l2}=    Link Lengths Of Robot    ${robot}
    ${line}=    Line Within Reach    ${l1}    ${l2}    slope=${SLOPE}    intercept=${INTERCEPT}
    ...    x_min=${X_MIN}    x_max=${X_MAX}
    ${job_id}=    Start Training    l1=${l1}    l2=${l2}    dataset=line
    ...    slope=${line}[slope]    intercept=${line}[intercept]    x_min=${line}[x_min]    x_max=${line}[x_max]
    ...    n_train=${N_TRAIN}    n_eval=${N_EVAL}    epochs=${EPOCHS}    physics_weight=${LAMBDA}    robot_id=${robot}
    ${job}=    Wait Until Training Finishes    ${job_id}    timeout=${TRAIN_TIMEOUT}
    Should Be Equal    ${job}[status]    succeeded
    Deploy Model    robot_id=${robot}
    Deployed Model Should Be    robot_id=${robot}
    @{positions}=    Positions Along Line    ${PLACEMENTS}
    ...    slope=${line}[slope]    intercept=${line}[intercept]    x_min=${line}[x_min]    x_max=${line}[x_max]
    @{route}=    Route From End Effector    ${positions}    max_step=${MAX_STEP}    robot_id=${robot}
    FOR    ${position}    IN    @{route}
        ${object_id}=    Place Object    ${position}    robot_id=${robot}
        TRY
            Wait Until Arm Reaches Object    ${object_id}
            ...    tolerance=${TOLERANCE}    timeout=${REACH_TIMEOUT}    hold=${HOLD}    robot_id=${robot}
        FINALLY
            Remove Object    ${object_id}    robot_id=${robot}
        END
    END
    ${latency}=    Get Latency    robot_id=${robot}
    Latency Should Include Stage    end_to_end    ${latency}
