"""pinn and the robots' descriptions: a deploy that does not fit is refused (409, nothing
changed); every described robot gets a fitting model (reused from the registry, or trained for its
own geometry). The policy as a pure unit, then on a loopback router with real sim_robot nodes."""

from __future__ import annotations

import math
from contextlib import ExitStack

import pytest
import zenoh

from services.common import keys
from services.common.bus import open_session
from services.common.messages import ModelInfo, ModelList, Planar2RSpec, RobotDescription, UrdfSpec
from services.common.runtime import ServiceRuntime
from services.pinn.config import PinnSettings
from services.pinn.fleet import Deploy, Train, Unfit, plan
from services.pinn.node import PinnNode, registry_root
from tests.conftest import wait_until
from tests.pinn.test_node import query, tiny_model_ids
from tests.sim_robot.test_node import node_running

FULL = [[-math.pi, math.pi], [-math.pi, math.pi]]


def planar(robot: str, lengths=(0.5, 0.4), limits=FULL) -> RobotDescription:
    return RobotDescription(
        robot=robot,
        arm="planar2r",
        link_lengths=list(lengths),
        joint_names=["j1", "j2"],
        joint_limits=limits,
    )


def model(model_id: str, lengths=(0.5, 0.4)) -> ModelInfo:
    return ModelInfo(model_id=model_id, robot=Planar2RSpec(link_lengths=list(lengths)))


# ---------------------------------------------------------------- the policy, pure


def test_a_robot_with_a_fitting_model_deployed_needs_nothing():
    assert plan({"arm0": planar("arm0")}, {"arm0": "m1"}, [model("m1")], {}) == []


def test_a_fitting_model_of_the_registry_is_deployed_before_anything_is_trained():
    models = [model("m2", (0.3, 0.25)), model("m1")]
    actions = plan(
        {"arm0": planar("arm0"), "arm1": planar("arm1", (0.3, 0.25))}, {"arm1": "m1"}, models, {}
    )
    assert actions == [Deploy("arm0", "m1"), Deploy("arm1", "m2")]


def test_one_training_per_geometry_for_the_robots_that_lack_one():
    descriptions = {
        "a": planar("a", (0.3, 0.25)),
        "b": planar("b", (0.3, 0.25)),
        "c": planar("c", (0.45, 0.35)),
    }
    actions = plan(descriptions, {}, [model("m1")], {})
    assert actions == [
        Train("a", Planar2RSpec(link_lengths=[0.3, 0.25])),
        Train("c", Planar2RSpec(link_lengths=[0.45, 0.35])),
    ]
    # While they train, nothing more is started (b waits for a's model of its geometry).
    training = {
        "a": Planar2RSpec(link_lengths=[0.3, 0.25]),
        "c": Planar2RSpec(link_lengths=[0.45, 0.35]),
    }
    assert plan(descriptions, {}, [model("m1")], training) == []


def test_a_robot_no_trainable_model_fits_is_reported_not_trained_for():
    narrow = planar("n", limits=[[-1.0, 1.0], [-1.0, 1.0]])
    (action,) = plan({"n": narrow}, {}, [model("m1")], {})
    assert isinstance(action, Unfit) and action.reason.startswith("joint_limits[0]")


def test_a_spatial_robot_gets_a_urdf_training():
    from services.kinematics import tool_camera

    chain = tool_camera.arm_chain("kuka_iiwa")
    d = RobotDescription(
        robot="k",
        arm="kuka_iiwa",
        joint_names=list(chain.joint_names),
        joint_limits=[[lo, hi] for lo, hi in zip(chain.lower, chain.upper)],
    )
    assert plan({"k": d}, {"k": "m1"}, [model("m1")], {}) == [
        Train("k", UrdfSpec(name="kuka_iiwa"))
    ]


# ---------------------------------------------------------------- on the bus


def _pinn(router_endpoint, data_dir, **overrides):
    settings = PinnSettings(
        zenoh_connect=[router_endpoint],
        data_dir=data_dir,
        fleet_poll_s=0.3,
        train_nice=0,
        **overrides,
    )
    stack = ExitStack()
    s = stack.enter_context(open_session(settings))
    runtime = stack.enter_context(ServiceRuntime(s, "pinn"))
    return stack, stack.enter_context(PinnNode(s, runtime, settings))


@pytest.mark.transport
def test_a_deploy_that_does_not_fit_the_robot_is_refused_and_changes_nothing(
    tmp_path, router_endpoint, client_settings, session
):
    from services.pinn.registry import Registry

    first, second = tiny_model_ids(registry_root(tmp_path), 2)  # both for 0.5 + 0.4 m
    Registry(registry_root(tmp_path)).deploy("arm1", first)
    with node_running(
        client_settings, robot_id="arm1", link_lengths=[0.3, 0.25], camera_rate_hz=0.0
    ):
        stack, pinn = _pinn(router_endpoint, tmp_path, bootstrap=False)
        with stack:
            wait_until(lambda: pinn.descriptions.get("arm1"), timeout=10, what="arm1's description")
            before, _ = query(session, keys.pinn_models("list"))
            table = (registry_root(tmp_path) / "deployments.json").read_bytes()
            _, err = query(
                session, keys.pinn_models("deploy"), {"model_id": second, "robot_id": "arm1"}
            )
            assert err["status"] == 409 and err["field"] == "model_id"
            assert (
                "arm1" in err["error"]
                and "link_lengths[0]" in err["error"]
                and "[0.3, 0.25]" in err["error"]
            )
            after, _ = query(session, keys.pinn_models("list"))
            assert ModelList.model_validate_json(after) == ModelList.model_validate_json(before)
            assert (registry_root(tmp_path) / "deployments.json").read_bytes() == table
            assert pinn.deployed("arm1") == first
            # A robot that has not described itself takes the model as before.
            body, err = query(
                session, keys.pinn_models("deploy"), {"model_id": second, "robot_id": "arm9"}
            )
            assert err is None and ModelList.model_validate_json(body).deployed["arm9"] == second


@pytest.mark.transport
def test_each_described_robot_gets_a_model_of_its_own_geometry(
    tmp_path, router_endpoint, client_settings, session
):
    (default,) = tiny_model_ids(registry_root(tmp_path), 1)
    with ExitStack() as robots:
        robots.enter_context(node_running(client_settings, robot_id="arm0", camera_rate_hz=0.0))
        robots.enter_context(
            node_running(
                client_settings,
                robot_id="arm1",
                link_lengths=[0.3, 0.25],
                camera_rate_hz=0.0,
                instance="t1",
            )
        )
        robots.enter_context(
            node_running(
                client_settings,
                robot_id="arm2",
                link_lengths=[0.3, 0.25],
                camera_rate_hz=0.0,
                instance="t2",
            )
        )
        wait_until(
            lambda: (
                len(
                    list(
                        session.get(
                            keys.description("*"),
                            timeout=1.0,
                            target=zenoh.QueryTarget.ALL,
                            consolidation=zenoh.ConsolidationMode.NONE,
                        )
                    )
                )
                == 3
            ),
            what="the three descriptions",
        )
        stack, pinn = _pinn(
            router_endpoint, tmp_path, bootstrap=True, bootstrap_epochs=20, bootstrap_n_train=200
        )
        with stack:
            deployed = wait_until(
                lambda: (
                    (d := pinn.model_list().deployed) and {"arm0", "arm1", "arm2"} <= set(d) and d
                ),
                timeout=60,
                what="a model for each robot",
            )
            assert deployed["arm0"] == default  # the registry's fitting model, not a new training
            assert deployed["arm1"] == deployed["arm2"] != default  # one training for both
            assert pinn.registry.info(deployed["arm1"]).robot == Planar2RSpec(
                link_lengths=[0.3, 0.25]
            )
            trained = [m for m in pinn.registry.list() if m.model_id != default]
            assert len(trained) == 1
