*** Settings ***
Documentation       The web console, driven as a person would drive it, in a real (headless) Chromium:
...                 open it, watch the camera and the table, click the table to place an object and
...                 see the arm reach it (checked against ``GET /robots/{id}/state`` too), see an
...                 obstacle declared through the API drawn on the table and gone once removed, try a
...                 bad input, train a model from the form while its loss curve is drawn, and deploy
...                 it from the models list. Each step puts a screenshot into the log.
...
...                 Run against a stack started by ``make up``:
...                 ``robot --rpa --outputdir out/console rpa/console.robot``
...                 (``--variable BASE_URL:http://127.0.0.1:8080``, ``--variable API_TOKEN:...``
...                 when the gateway runs with ``PINNBOT_API_TOKEN``).
Library             SeleniumLibrary    timeout=10 s    screenshot_root_directory=EMBED
Library             PinnbotLibrary/    base_url=${BASE_URL}    api_token=${API_TOKEN}
Suite Setup         Wait Until Gateway Is Ready    timeout=${READY_TIMEOUT}
Suite Teardown      Close Console


*** Variables ***
${BASE_URL}             http://127.0.0.1:8080
${API_TOKEN}            ${EMPTY}
${ROBOT_ID}             arm0
${READY_TIMEOUT}        2 min

# What the console must show (the issue's numbers).
${MAX_LOAD_S}           1.0
${MIN_CAMERA_FPS}       15
${MIN_TOP_VIEW_RATE}    20

# The object: placed this far (m) from where the end effector is, so that its camera sees it.
${OBJECT_DX}            -0.06
${OBJECT_DY}            0.04
${TOLERANCE}            0.002
${REACH_TIMEOUT}        30 s

# The obstacle: a box turned 30° about z, where the planar arm (0.9 m reach) cannot touch it.
${OBSTACLE_AT}          -0.7, -0.7, 0.05
${OBSTACLE_SIZE}        0.06, 0.06, 0.1
${OBSTACLE_TURN}        0, 0, 0.258819, 0.965926

# The training typed into the form (the paper's arm and line; few epochs for a quick run).
${EPOCHS}               300
${LAMBDA}               0.6
${TRAIN_TIMEOUT}        3 min


*** Tasks ***
Open The Console
    [Documentation]    The page loads within ${MAX_LOAD_S} s and shows every service alive.
    ${load_s}=    Open Console    api_token=${API_TOKEN}
    Should Be True    ${load_s} <= ${MAX_LOAD_S}    the console took ${load_s} s to load
    Console Should Show Services Alive
    Capture Console Step    the console, opened

Watch The Camera And The Table
    [Documentation]    The camera stream and the top view run at the issue's rates, in the browser.
    Wait Until Camera Shows Frames    minimum_fps=${MIN_CAMERA_FPS}
    Wait Until Top View Updates    minimum_rate=${MIN_TOP_VIEW_RATE}
    Console Latency Should Include Stage    render
    Capture Console Step    the camera and the table, live

Place An Object With A Click And See It Reached
    [Documentation]    A click on the table places an object; the page marks it reached, and the
    ...                API's state agrees; then it is removed from the page.
    ${point}=    Point Near End Effector    dx=${OBJECT_DX}    dy=${OBJECT_DY}
    ${object_id}=    Click Table At    ${point}
    Capture Console Step    object ${object_id} placed at ${point}
    Wait Until Console Shows Object Reached    ${object_id}
    ...    tolerance=${TOLERANCE}    timeout=${REACH_TIMEOUT}    robot_id=${ROBOT_ID}
    Console Latency Should Include Stage    end_to_end
    Capture Console Step    object ${object_id} reached
    Remove Object From Console    ${object_id}

See Obstacles Drawn Live On The Table
    [Documentation]    An obstacle declared through the API (not the page) is drawn on the table
    ...                (its footprint in the obstacle colour), listed and counted in the robot's
    ...                state line; removed through the API, it is gone from all three.
    ${obstacle_id}=    Declare Obstacle    box    position=${OBSTACLE_AT}    size=${OBSTACLE_SIZE}
    ...    orientation=${OBSTACLE_TURN}    robot_id=${ROBOT_ID}
    Wait Until Console Draws Obstacle    ${obstacle_id}
    Console State Should Show    obstacles=1    blocked=0
    Capture Console Step    obstacle ${obstacle_id} drawn on the table
    Remove Obstacle    ${obstacle_id}    robot_id=${ROBOT_ID}
    Wait Until Console Shows No Obstacle    ${obstacle_id}
    Console State Should Show    obstacles=0
    Capture Console Step    obstacle ${obstacle_id} removed

Bad Input Shows The API's Message Next To The Field
    [Documentation]    The form sends what was typed; the API's 422 is shown beside the field.
    Fill Training Form    epochs=0
    Click Button    id:train-start
    Field Error Should Be Shown    epochs    greater than or equal to 1
    Capture Console Step    the API's 422 next to the epochs field

Train From The Form And Watch The Loss Curve
    [Documentation]    The paper's inputs typed into the form; the curve is drawn from the job's events.
    ${job_id}=    Start Training From Console
    ...    l1=0.5    l2=0.4    slope=0.5    intercept=0.2    x_min=-0.3    x_max=0.6
    ...    epochs=${EPOCHS}    physics_weight=${LAMBDA}
    ${job}=    Wait Until Console Job Is    succeeded    timeout=${TRAIN_TIMEOUT}    minimum_points=3
    Capture Console Step    job ${job_id} succeeded: its loss curve

Deploy The Model From The Page
    [Documentation]    The deploy button of the new model; the page and ``GET /models`` agree.
    ${model_id}=    Deploy Model From Console    robot_id=${ROBOT_ID}
    Capture Console Step    model ${model_id} deployed
