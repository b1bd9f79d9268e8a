"""The documentation site: the generated reference pages say what the code does (every settings
field under the environment variables it reads, every route of the gateway's OpenAPI schema,
every key function), and `mkdocs build --strict` of the site passes, with nothing loaded from
outside when a page is viewed. No sockets: the gateway app is built for its schema only."""

from __future__ import annotations

import importlib.util
import inspect
import os
import re
import shutil
import subprocess
import sys
import typing
from pathlib import Path

import pytest
import yaml
from pydantic import AliasChoices, ValidationError

from services.common import keys
from tests.conftest import ROOT
from tools import docs_reference as ref

SERVICES = {"gateway", "orchestrator", "perception", "pinn", "ros2_bridge", "sim_robot"}


def sections(page: str) -> dict[str, str]:
    """{`## heading`: its text up to the next one}."""
    parts = re.split(r"^## (.+)$", page, flags=re.MULTILINE)
    return {parts[i].strip(): parts[i + 1] for i in range(1, len(parts), 2)}


def row(section: str, first_cell: str) -> str:
    rows = [line for line in section.splitlines() if line.startswith(f"| {first_cell} |")]
    assert len(rows) == 1, f"{first_cell}: {len(rows)} rows"
    return rows[0]


@pytest.fixture(scope="module")
def settings_classes():
    found = ref.settings_classes()
    assert SERVICES <= {service for service, _ in found}
    return found


@pytest.fixture(scope="module")
def configuration(settings_classes):
    return sections(ref.configuration_page())


@pytest.fixture
def no_pinnbot_env(monkeypatch):
    for name in list(os.environ):
        if name.upper().startswith("PINNBOT_") or name.upper() in ("ROS_DOMAIN_ID",):
            monkeypatch.delenv(name)
    return monkeypatch


# ---------------------------------------------------------------- configuration


def _alias_names(alias: object) -> list[str]:
    if isinstance(alias, AliasChoices):
        return [choice for choice in alias.choices if isinstance(choice, str)]
    return [alias] if isinstance(alias, str) else []


def test_every_settings_field_appears_under_its_env_name(settings_classes, configuration):
    for service, cls in settings_classes:
        section = configuration[service]
        prefix = cls.model_config["env_prefix"]
        assert f"`{cls.__name__}`" in section and f"`{prefix}`" in section
        for name, field in cls.model_fields.items():
            line = row(section, f"`{name}`")
            for env in [
                f"{prefix}{name.upper()}",
                *map(str.upper, _alias_names(field.validation_alias)),
            ]:
                assert f"`{env}`" in line, f"{service}.{name}: {env} missing from {line}"


def test_field_docstrings_come_from_the_source(settings_classes, configuration):
    assert "Endpoints to connect to" in row(configuration["Every service"], "`zenoh_connect`")
    gateway = configuration["gateway"]
    assert "`Authorization: Bearer <token>`" in row(gateway, "`api_token`")
    assert "Shared by every service" in row(gateway, "`zenoh_connect`")
    assert "`PINNBOT_DATA_DIR`" in row(gateway, "`data_dir`")
    assert "`8080`" in row(gateway, "`http_port`")
    # Each docstring written under a field is in its row (the shared ones in "Every service").
    for service, cls in settings_classes:
        docs = ref.field_docstrings(cls)
        for name in cls.model_fields:
            shared = ref.defining_class(cls, name) is not cls
            if name in docs and not shared:
                assert ref.inline(docs[name]) in row(configuration[service], f"`{name}`")


def _scalar(annotation) -> type | None:
    args = [a for a in typing.get_args(annotation) if a is not type(None)]
    if annotation in (int, float, bool):
        return annotation
    return args[0] if len(args) == 1 and args[0] in (int, float, bool) else None


def test_each_listed_env_name_is_read(settings_classes, no_pinnbot_env):
    """Every variable the page lists for a number or flag field is read: a value that is no
    number makes the settings refuse to load, naming that field."""
    checked = 0
    for _service, cls in settings_classes:
        for name, names in ref.env_names(cls).items():
            if _scalar(cls.model_fields[name].annotation) is None:
                continue
            for env in names:
                no_pinnbot_env.setenv(env, "not-a-number")
                with pytest.raises(ValidationError) as caught:
                    cls()
                no_pinnbot_env.delenv(env)
                # The error names the field, or one of its aliases (pydantic names the first).
                assert any(
                    str(error["loc"][0]).upper() in {name.upper(), *names}
                    for error in caught.value.errors()
                ), f"{cls.__name__}.{name}: {env} not read"
                checked += 1
    assert checked > 50


# ---------------------------------------------------------------- HTTP API


@pytest.fixture(scope="module")
def schema():
    return ref.openapi_schema()


def test_api_page_lists_every_route_and_method(schema):
    page = ref.http_api_page(schema)
    ops = ref.operations(schema)
    paths = {path for _, path, _ in ops}
    assert {"/train", "/train/{job_id}", "/infer", "/robots/{robot_id}/state", "/metrics"} <= paths
    for path, item in schema["paths"].items():
        for method, op in item.items():
            heading = f"### {method.upper()} {path} {{#"
            assert heading in page, f"{method.upper()} {path} missing"
            section = page.split(heading, 1)[1].split("\n### ", 1)[0]
            assert op["summary"] in section
            for status in op["responses"]:
                assert f"| `{status}` |" in section, f"{method.upper()} {path}: {status}"
            body = op.get("requestBody", {}).get("content", {}).get("application/json")
            if body and "$ref" in body["schema"]:
                assert f"`{body['schema']['$ref'].rsplit('/', 1)[-1]}`" in section
    for name in schema["components"]["schemas"]:
        assert f"### {name} {{#{ref.model_anchor(name)}}}" in page


def test_the_schema_is_built_without_a_bus():
    with pytest.raises(RuntimeError, match="no Zenoh session"):
        ref._NoSession().declare_subscriber("pinnbot/**", print)


# ---------------------------------------------------------------- Zenoh keys


def test_keys_page_lists_every_public_key_function():
    page = ref.zenoh_keys_page()
    functions = [
        name
        for name, fn in inspect.getmembers(keys, inspect.isfunction)
        if fn.__module__ == keys.__name__
        and not name.startswith("_")
        and inspect.signature(fn).return_annotation in (str, "str")  # not the parsers
    ]
    assert {"joint_states", "scene", "pinn_replica", "alive"} <= set(functions)
    assert "parse_held_by" not in functions
    rows = sections(page)["Key functions"]
    for name in functions:
        assert f"| `{name}(" in rows, f"{name} missing"
    assert "`pinnbot/robots/<robot>/joint_states`" in row(rows, "`joint_states(robot)`")
    assert "`pinnbot/robots/<robot>/scene/**`" in row(rows, "`scene(robot, verb='**')`")
    assert "`pinnbot/pinn/replicas/<instance>/ik`" in row(rows, "`pinn_replica(instance, key)`")
    for name in ("PINN_IK", "PINN_IK_API", "PERCEPTION_LOCATORS"):
        assert f"`{getattr(keys, name)}`" in row(sections(page)["Key constants"], f"`{name}`")


# ---------------------------------------------------------------- the site


needs_mkdocs = pytest.mark.skipif(
    importlib.util.find_spec("mkdocs") is None or importlib.util.find_spec("material") is None,
    reason="mkdocs and mkdocs-material not installed (`make docs` installs requirements-docs.txt)",
)


@pytest.fixture(scope="module")
def site_source(tmp_path_factory):
    """A copy of docs/ with the reference pages generated into it, and mkdocs.yml pointed at it:
    (the copy's mkdocs.yml, its docs dir). The work tree's docs/reference/ stays as it is."""
    root = tmp_path_factory.mktemp("site")
    docs = root / "docs"
    shutil.copytree(ROOT / "docs", docs, ignore=shutil.ignore_patterns("reference"))
    ref.write_pages(docs / "reference")
    config = yaml.safe_load((ROOT / "mkdocs.yml").read_text())
    config.update(docs_dir=str(docs), site_dir=str(root / "site"))
    (root / "mkdocs.yml").write_text(yaml.safe_dump(config, sort_keys=False))
    return root / "mkdocs.yml", docs


def build(config: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "-f", str(config)],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
        env={**os.environ, "NO_MKDOCS_2_WARNING": "1"},
        check=False,
    )


def nav_pages(nav: list) -> list[str]:
    """The files of a mkdocs nav, sections flattened."""
    found = []
    for entry in nav:
        for value in entry.values() if isinstance(entry, dict) else [entry]:
            found += nav_pages(value) if isinstance(value, list) else [value]
    return found


ASSET_FROM_OUTSIDE = re.compile(
    r"<(?:link|script|img|iframe|source|video|audio)\b[^>]*\b(?:href|src)=[\"']?(?:https?:)?//"
    r"|url\(\s*[\"']?(?:https?:)?//|@import\s+(?:url\()?[\"']?(?:https?:)?//",
    re.IGNORECASE,
)


@needs_mkdocs
def test_mkdocs_build_strict_passes(site_source):
    config, docs = site_source
    done = build(config)
    assert done.returncode == 0, done.stdout + done.stderr
    site = config.parent / "site"
    pages = nav_pages(yaml.safe_load(config.read_text())["nav"])
    # Every page, hand-written and generated, is in the nav once.
    written = sorted(str(p.relative_to(docs)) for p in docs.rglob("*.md"))
    assert sorted(pages) == written and "reference/access.md" in pages
    for page in [*pages, "reference/PinnbotLibrary.html", "console.png"]:
        assert (site / re.sub(r"\.md$", ".html", page)).is_file(), page
    assert 'href="reference/PinnbotLibrary.html"' in (site / "rpa-keywords.html").read_text()
    # Nothing a page loads comes from outside (no Google Fonts, no CDN): links in text are fine.
    for path in site.rglob("*"):
        if path.suffix in (".html", ".css", ".js"):
            text = path.read_text(encoding="utf-8", errors="replace")
            found = ASSET_FROM_OUTSIDE.search(text)
            assert found is None, (
                f"{path.relative_to(site)}: {text[found.start() : found.end() + 80]}"
            )
            assert "fonts.googleapis" not in text and "fonts.gstatic" not in text, path
            # material's script fetches mermaid from a CDN for a page with a diagram: none here.
            if path.suffix == ".html":
                assert 'class="mermaid"' not in text, path


@needs_mkdocs
def test_a_broken_link_fails_the_build(site_source, tmp_path):
    config, docs = site_source
    broken = tmp_path / "docs"
    shutil.copytree(docs, broken)
    with (broken / "results.md").open("a") as page:
        page.write("\nSee [the missing page](nowhere.md).\n")
    settings = yaml.safe_load(config.read_text())
    settings.update(docs_dir=str(broken), site_dir=str(tmp_path / "site"))
    (tmp_path / "mkdocs.yml").write_text(yaml.safe_dump(settings, sort_keys=False))
    done = build(tmp_path / "mkdocs.yml")
    assert done.returncode != 0 and "nowhere.md" in done.stdout + done.stderr


# ---------------------------------------------------------------- access rules


def test_access_page_shows_every_identity_and_grant():
    from dataclasses import fields

    from services.common import access

    page = ref.access_page()
    for identity, grants in access.TABLE.items():
        row = next(line for line in page.splitlines() if line.startswith(f"| `{identity}` |"))
        for column in (f.name for f in fields(access.Grants)):
            for key in getattr(grants, column):
                assert f"`{key}`" in row, f"{identity}: {column} {key} missing"
