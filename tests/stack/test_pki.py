"""`python -m services.stack.pki`: the CA and the identities, what a re-run keeps, what it renews,
and the files' checks (`services.common.tls`) that a service runs before it opens a session."""

from __future__ import annotations

import shutil
import stat
import subprocess
from datetime import UTC, datetime, timedelta
from pathlib import Path

import pytest

from services.common import access
from services.common.tls import (
    Certificate,
    TlsFileError,
    check_identity,
    expiring,
    folder_warnings,
    read_ca,
)
from services.stack.pki import IDENTITIES, certificates, main, make_pki
from tests.conftest import ROOT

EXPECTED = ("router", "sim_robot", "perception", "orchestrator", "pinn", "gateway")


def _mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def _contents(tls_dir: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(tls_dir.iterdir()) if p.is_file()}


def test_a_ca_and_one_identity_each_with_its_name_as_common_name(pki_dir):
    assert set(EXPECTED) | {"ros2_bridge", "observer"} == set(IDENTITIES)
    assert set(IDENTITIES) == {access.ROUTER, *access.TABLE}
    assert read_ca(pki_dir).common_name == "pinnbot bus CA"
    for identity in IDENTITIES:
        cert = check_identity(pki_dir, identity)  # a pair, signed by ca.pem, in date
        assert cert.common_name == identity
    router = check_identity(pki_dir, "router")
    assert {"localhost", "127.0.0.1"} <= set(router.names)
    # The services dial each other on loopback as peers and check the name; the observer
    # never listens, so nobody can take it for a server.
    assert {"localhost", "127.0.0.1"} <= set(check_identity(pki_dir, "pinn").names)
    assert check_identity(pki_dir, "observer").names == ()


def test_keys_are_private_and_the_folder_closed(pki_dir):
    assert _mode(pki_dir) == 0o700
    for identity in ("ca", *IDENTITIES):
        assert _mode(pki_dir / f"{identity}.key") == 0o600, identity
        assert _mode(pki_dir / f"{identity}.pem") == 0o644, identity
    assert not [p for p in pki_dir.iterdir() if p.name.startswith(".")], "temporary files left"


def test_a_rerun_keeps_everything_that_is_good(tmp_path, pki_dir):
    tls_dir = tmp_path / "pki"
    shutil.copytree(pki_dir, tls_dir)
    before = _contents(tls_dir)
    outcomes = make_pki(tls_dir)
    assert [(o.identity, o.made) for o in outcomes] == [("ca", False)] + [
        (i, False) for i in IDENTITIES
    ]
    assert _contents(tls_dir) == before


def test_a_bad_or_missing_file_is_made_anew_alone(tmp_path, pki_dir):
    tls_dir = tmp_path / "pki"
    shutil.copytree(pki_dir, tls_dir)
    before = _contents(tls_dir)
    (tls_dir / "perception.pem").unlink()
    shutil.copy(tls_dir / "observer.key", tls_dir / "pinn.key")  # not pinn.pem's key
    outcomes = {o.identity: o for o in make_pki(tls_dir)}
    assert {i for i, o in outcomes.items() if o.made} == {"perception", "pinn"}
    assert "no such file" in outcomes["perception"].reason
    assert "is not the key of pinn.pem" in outcomes["pinn"].reason
    after = _contents(tls_dir)
    changed = {name for name in before if before[name] != after[name]}
    assert changed == {"perception.key", "perception.pem", "pinn.key", "pinn.pem"}
    check_identity(tls_dir, "pinn")
    check_identity(tls_dir, "perception")


@pytest.mark.parametrize("damage", ["missing", "another key"])
def test_a_new_ca_makes_every_identity_anew(tmp_path, pki_dir, damage):
    tls_dir = tmp_path / "pki"
    shutil.copytree(pki_dir, tls_dir)
    if damage == "missing":
        (tls_dir / "ca.key").unlink()
    else:  # what it signed would not verify against ca.pem
        shutil.copy(tls_dir / "router.key", tls_dir / "ca.key")
    outcomes = make_pki(tls_dir)
    assert all(o.made for o in outcomes)
    assert "ca.key" in outcomes[0].reason
    assert {o.reason for o in outcomes[1:]} == {"new CA"}
    for identity in IDENTITIES:
        check_identity(tls_dir, identity)


def test_rotate_makes_every_key_and_certificate_anew(tmp_path, pki_dir):
    tls_dir = tmp_path / "pki"
    shutil.copytree(pki_dir, tls_dir)
    before = _contents(tls_dir)
    assert all(o.made and o.reason == "rotate" for o in make_pki(tls_dir, rotate=True))
    after = _contents(tls_dir)
    assert all(before[name] != after[name] for name in before)
    # A certificate of the old CA no longer verifies against the new one.
    shutil.copy(pki_dir / "gateway.pem", tls_dir / "gateway.pem")
    shutil.copy(pki_dir / "gateway.key", tls_dir / "gateway.key")
    with pytest.raises(TlsFileError, match=r"gateway\.pem: does not verify against ca\.pem"):
        check_identity(tls_dir, "gateway")


def test_a_router_name_asked_for_renews_the_routers_certificate_only(tmp_path, pki_dir):
    tls_dir = tmp_path / "pki"
    shutil.copytree(pki_dir, tls_dir)
    outcomes = make_pki(tls_dir, router_names=["robot-host", "10.0.0.2"])
    assert [o.identity for o in outcomes if o.made] == ["router"]
    assert "lacks the names robot-host, 10.0.0.2" in outcomes[1].reason
    names = set(check_identity(tls_dir, "router").names)
    assert {"localhost", "127.0.0.1", "robot-host", "10.0.0.2"} <= names
    # Asked again without the names, the router keeps them: a superset is still good.
    assert not [o for o in make_pki(tls_dir) if o.made]


def test_the_files_that_do_not_fit_are_named(tmp_path, pki_dir):
    tls_dir = tmp_path / "pki"
    shutil.copytree(pki_dir, tls_dir)
    other = tmp_path / "other-ca"
    make_pki(other, identities=["orchestrator"])
    shutil.copy(other / "orchestrator.pem", tls_dir / "orchestrator.pem")
    shutil.copy(other / "orchestrator.key", tls_dir / "orchestrator.key")
    with pytest.raises(TlsFileError, match=r"orchestrator\.pem: does not verify against ca\.pem"):
        check_identity(tls_dir, "orchestrator")
    # A good pair of another identity is still not this one's: the access rules go by the name.
    shutil.copy(tls_dir / "observer.pem", tls_dir / "gateway.pem")
    shutil.copy(tls_dir / "observer.key", tls_dir / "gateway.key")
    with pytest.raises(TlsFileError, match=r"gateway\.pem: is issued to 'observer'"):
        check_identity(tls_dir, "gateway")
    (tls_dir / "pinn.key").write_text("not a key\n")
    with pytest.raises(TlsFileError, match=r"pinn\.key: not a PEM private key"):
        check_identity(tls_dir, "pinn")
    (tls_dir / "sim_robot.key").unlink()
    with pytest.raises(TlsFileError, match=r"sim_robot\.key: no such file"):
        check_identity(tls_dir, "sim_robot")
    (tls_dir / "ca.pem").write_text("junk\n")
    with pytest.raises(TlsFileError, match=r"ca\.pem: not a PEM certificate"):
        check_identity(tls_dir, "router")


# ---------------------------------------------------------------- expiry (the pure part)

NOW = datetime(2030, 1, 1, tzinfo=UTC)


def _cert(name: str, days: float) -> Certificate:
    return Certificate(Path(f"/pki/{name}.pem"), name, NOW + timedelta(days=days))


def test_expiry_lists_the_expired_and_the_soon_expiring_soonest_first():
    certs = [_cert("pinn", 30), _cert("gateway", 13.5), _cert("router", -2), _cert("ca", 14)]
    found = expiring(certs, NOW)
    assert [e.certificate.common_name for e in found] == ["router", "gateway", "ca"]
    assert [e.expired for e in found] == [True, False, False]
    assert found[0].describe() == "/pki/router.pem (router) expired on 2029-12-30 00:00 UTC"
    assert "expires in 13.5 days" in found[1].describe()
    assert [e.certificate.common_name for e in expiring(certs, NOW, within_days=0)] == ["router"]
    assert expiring(certs, NOW - timedelta(days=100), within_days=14) == []


def test_expiry_refuses_a_naive_time_and_a_negative_window():
    with pytest.raises(ValueError, match="now"):
        expiring([_cert("pinn", 1)], datetime(2030, 1, 1))
    with pytest.raises(ValueError, match="within_days"):
        expiring([_cert("pinn", 1)], NOW, within_days=-1)


def test_certificates_of_one_day_are_reported_and_expired_a_day_later(tmp_path):
    tls_dir = tmp_path / "pki"
    make_pki(tls_dir, days=1, identities=["observer"])
    certs = certificates(tls_dir, ["observer"])
    now = datetime.now(UTC)
    assert [e.certificate.common_name for e in expiring(certs, now)] == ["observer"]
    assert [e.expired for e in expiring(certs, now + timedelta(days=2))] == [True]


# ---------------------------------------------------------------- the command


def test_the_command_makes_keeps_and_refuses_bad_arguments(tmp_path, capsys):
    tls_dir = tmp_path / "pki"
    assert main([str(tls_dir), "--router-name", "robot-host"]) == 0
    out = capsys.readouterr().out
    assert "router        made: new CA" in out and "observer      made: new CA" in out
    assert main([str(tls_dir)]) == 0
    assert "made" not in capsys.readouterr().out
    assert main([str(tls_dir), "--days", "0"]) == 1
    assert "--days: at least 1" in capsys.readouterr().err
    assert main([str(tls_dir), "--router-name", "a b"]) == 1
    assert "--router-name" in capsys.readouterr().err
    with pytest.raises(ValueError, match="identity"):
        make_pki(tls_dir, identities=["../etc"])


def test_make_pki_and_make_up_with_tls_dir_run_the_module():
    # Dry runs: the recipes, not a venv build.
    def recipe(*args: str) -> str:
        result = subprocess.run(
            # --no-print-directory: under another make (CI's `make test`), make -n would end
            # with "make[1]: Leaving directory ..." instead of the recipe
            ["make", "-n", "--no-print-directory", *args],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=30,
            check=True,
        )
        return result.stdout.strip().splitlines()[-1]

    assert recipe("pki").endswith("-m services.stack.pki out/pki")
    assert recipe("pki", "TLS_DIR=/tmp/x", "PKI_ARGS=--rotate").endswith(
        "-m services.stack.pki /tmp/x --rotate"
    )
    up = recipe("up", "TLS_DIR=out/pki")
    assert "-m services.stack.pki out/pki" in up
    assert f"PINNBOT_ZENOH_TLS_DIR={ROOT / 'out/pki'} " in up
    assert "PINNBOT_ZENOH_TLS_DIR" not in recipe("up")  # the default stays plain


def test_a_folder_reports_what_expires_soon_and_what_is_unusable(tmp_path, pki_dir):
    """`tls.folder_warnings`, what /readyz reports as degraded: nothing for fresh certificates;
    each identity whose certificate expires within 14 days, named with the days left; a file that
    no longer checks out, named."""
    now = datetime.now(UTC)
    assert folder_warnings(pki_dir, now) == []
    soon = tmp_path / "soon"
    make_pki(soon, days=3, identities=["gateway", "pinn"])
    warnings = folder_warnings(soon, now)
    assert len(warnings) == 2 and all(
        "expires in" in w and "make pki --rotate" in w for w in warnings
    )
    assert any("gateway.pem (gateway)" in w for w in warnings)
    assert any("pinn.pem (pinn)" in w for w in warnings)
    days = [float(w.split("expires in ")[1].split(" days")[0]) for w in warnings]
    assert all(2.9 < d <= 3.0 for d in days)
    (soon / "pinn.key").unlink()
    assert any("pinn.key: no such file" in w for w in folder_warnings(soon, now))
    # Seen from later on: expired.
    later = folder_warnings(soon, now + timedelta(days=5))
    assert any("gateway.pem (gateway) expired" in w for w in later)


# ---------------------------------------------------------------- names, and the compose folder


def test_name_adds_a_name_to_any_identitys_certificate_and_a_rerun_with_it_keeps_it(tmp_path):
    tls_dir = tmp_path / "pki"
    make_pki(tls_dir, names={"sim_robot": ["sim_robot_arm2"], "observer": ["tools"]})
    assert set(check_identity(tls_dir, "sim_robot").names) == {
        "localhost",
        "127.0.0.1",
        "sim_robot_arm2",
    }
    assert check_identity(tls_dir, "observer").names == ("tools",)
    again = {o.identity: o.made for o in make_pki(tls_dir, names={"sim_robot": ["sim_robot_arm2"]})}
    assert not any(again.values()), again
    # A name asked for that the certificate lacks: that identity alone is made anew.
    outcomes = {o.identity: o for o in make_pki(tls_dir, names={"pinn": ["pinn_7"]})}
    assert {i for i, o in outcomes.items() if o.made} == {"pinn"}
    assert "lacks the names pinn_7" in outcomes["pinn"].reason


def test_name_is_identity_equals_name_of_a_known_identity(tmp_path, capsys):
    assert main([str(tmp_path / "a"), "--name", "nobody=x"]) == 1
    assert "--name: IDENTITY=NAME" in capsys.readouterr().err
    assert main([str(tmp_path / "b"), "--name", "pinn=two words"]) == 1
    assert "--name: not a host name" in capsys.readouterr().err


def test_compose_adds_the_names_the_containers_dial_and_writes_the_router_configs(tmp_path):
    from services.stack.pki import COMPOSE_NAMES

    tls_dir = tmp_path / "pki"
    assert main([str(tls_dir), "--compose", "--name", "sim_robot=sim_robot_arm2"]) == 0
    for identity, names in COMPOSE_NAMES.items():
        assert set(names) <= set(check_identity(tls_dir, identity).names), identity
    assert "sim_robot_arm2" in check_identity(tls_dir, "sim_robot").names
    assert {"zenoh", "robot-host", "localhost", "127.0.0.1"} <= set(
        check_identity(tls_dir, "router").names
    )
    for name in ("zenohd.json5", "zenohd-compute.json5"):
        assert _mode(tls_dir / name) == 0o644  # no secret in it
    assert not [p for p in tls_dir.iterdir() if p.name.startswith(".")], "temporary files left"
    # A re-run keeps the certificates and writes the configurations anew (from the code).
    before = _contents(tls_dir)
    (tls_dir / "zenohd.json5").write_text("{}")
    assert main([str(tls_dir), "--compose", "--name", "sim_robot=sim_robot_arm2"]) == 0
    assert _contents(tls_dir) == before
