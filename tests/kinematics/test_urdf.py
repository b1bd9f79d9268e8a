"""URDF chains against PyBullet's own kinematics (DIRECT mode, one BulletClient per arm)."""

import numpy as np
import pybullet
import pytest
import torch
from pybullet_utils.bullet_client import BulletClient

from services.kinematics.urdf import bundled_chain, bundled_urdf_path, load_chain


@pytest.fixture(params=["kuka_iiwa", "franka_panda"])
def arm(request):
    chain = bundled_chain(request.param)
    bc = BulletClient(connection_mode=pybullet.DIRECT)
    body = bc.loadURDF(str(bundled_urdf_path(request.param)), useFixedBase=True)
    info = [bc.getJointInfo(body, j) for j in range(bc.getNumJoints(body))]
    joint_index = {i[1].decode(): i[0] for i in info}
    link_index = {i[12].decode(): i[0] for i in info}
    movable = [i[0] for i in info if i[2] != pybullet.JOINT_FIXED]
    try:
        yield chain, bc, body, joint_index, link_index, movable
    finally:
        bc.disconnect()


def _set(bc, body, chain, joint_index, q):
    for name, value in zip(chain.joint_names, q):
        bc.resetJointState(body, joint_index[name], float(value))


def test_chain_reads_seven_joints_and_limits(arm):
    chain, *_ = arm
    assert chain.dof == 7
    assert np.all(chain.lower < chain.upper)


def test_fk_agrees_with_pybullet(arm):
    chain, bc, body, joint_index, link_index, _ = arm
    rng = np.random.default_rng(1)
    for q in rng.uniform(chain.lower, chain.upper, (40, chain.dof)):
        _set(bc, body, chain, joint_index, q)
        state = bc.getLinkState(body, link_index[chain.tip], computeForwardKinematics=True)
        pose = chain.fk(q)
        rot = np.array(bc.getMatrixFromQuaternion(state[5])).reshape(3, 3)
        # getLinkState's worldLinkFrame (index 4) passes through single precision: ~1e-7 is its resolution.
        assert np.abs(pose[:3, 3] - np.array(state[4])).max() < 1e-6
        assert np.abs(pose[:3, :3] - rot).max() < 1e-6


def test_jacobian_agrees_with_pybullet_to_double_precision(arm):
    chain, bc, body, joint_index, link_index, movable = arm
    rng = np.random.default_rng(2)
    for q in rng.uniform(chain.lower, chain.upper, (20, chain.dof)):
        _set(bc, body, chain, joint_index, q)
        full_q = [bc.getJointState(body, j)[0] for j in movable]
        zeros = [0.0] * len(movable)
        jt, jr = bc.calculateJacobian(
            body, link_index[chain.tip], [0.0, 0.0, 0.0], full_q, zeros, zeros
        )
        ours = chain.jacobian(q)
        cols = [movable.index(joint_index[n]) for n in chain.joint_names]
        assert np.abs(np.array(jt)[:, cols] - ours[:3]).max() < 1e-12
        assert np.abs(np.array(jr)[:, cols] - ours[3:]).max() < 1e-12


def test_jacobian_matches_finite_differences_and_torch(arm):
    chain, *_ = arm
    q = np.random.default_rng(3).uniform(chain.lower, chain.upper, chain.dof)
    jac = chain.jacobian(q)
    eps = 1e-7
    for i in range(chain.dof):
        dq = np.zeros(chain.dof)
        dq[i] = eps
        dp = (chain.fk(q + dq)[:3, 3] - chain.fk(q - dq)[:3, 3]) / (2 * eps)
        assert np.allclose(dp, jac[:3, i], atol=1e-7)
    qt = torch.tensor(q, requires_grad=True)
    assert torch.allclose(chain.fk(qt), torch.tensor(chain.fk(q)), atol=1e-12)
    batch = np.stack([q, q * 0.5])
    assert np.allclose(chain.fk(batch)[1], chain.fk(q * 0.5), atol=1e-14)


def test_malformed_urdf_is_rejected(tmp_path):
    bad = tmp_path / "bad.urdf"
    bad.write_text(
        '<robot name="r"><link name="a"/><link name="b"/><joint name="j" type="planar"><parent link="a"/><child link="b"/></joint></robot>'
    )
    with pytest.raises(ValueError, match="unsupported type"):
        load_chain(bad, "b")
    with pytest.raises(ValueError, match="not in"):
        load_chain(bad, "nope")
