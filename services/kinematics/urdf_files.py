"""Where a user's URDF and the files it names come from: .urdf and .xacro files, and the meshes
(or textures) a URDF names as `package://`, `file://` or relative paths.

`urdf_arm` checks URDF text, wherever it came from (a file, the bus, a test); this module is the
file system's side: reading (xacro run when the file is one), and resolving a URDF's
`filename` through the URDF's folder, `PINNBOT_URDF_PACKAGE_PATH` and `ROS_PACKAGE_PATH`.
A xacro's `$(find PKG)` is resolved through the same folders (`package_folder`), so a vendor's
description package (ur_description, kortex_description, ...) works with no ROS installed.
"""

from __future__ import annotations

import os
import re
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence
from pathlib import Path
from urllib.parse import unquote, urlparse

from services.kinematics.urdf_arm import UrdfArm, UrdfError, parse_urdf_arm

PACKAGE_PATH_VARIABLES = ("PINNBOT_URDF_PACKAGE_PATH", "ROS_PACKAGE_PATH")


def read_urdf_text(path: str | Path, xacro_args: Mapping[str, str] | None = None) -> str:
    """The URDF text of a .urdf file, or of a xacro after processing it with `xacro_args`."""
    path = Path(path)
    if not path.is_file():
        raise UrdfError(f"no URDF file at {path}")
    text = path.read_text(encoding="utf-8")
    if not _is_xacro(path, text):
        return text
    return _run_xacro(path, xacro_args or {})


def _is_xacro(path: Path, text: str) -> bool:
    if path.suffix == ".xacro":
        return True
    # Some xacros are saved as .urdf; they declare the namespace and then use it.
    if "xmlns:xacro" not in text:
        return False
    if "${" in text or "$(" in text:
        return True
    try:
        root = ET.fromstring(text)
    except ET.ParseError:
        return False  # let parse_urdf_arm report the XML error on the text itself
    return any(_namespace(element.tag).endswith("xacro") for element in root.iter())


def _namespace(tag) -> str:
    return tag[1:].split("}", 1)[0] if isinstance(tag, str) and tag.startswith("{") else ""


def _run_xacro(path: Path, xacro_args: Mapping[str, str]) -> str:
    try:
        import xacro
        import xacro.substitution_args as substitution
    except ImportError as exc:
        raise UrdfError(f"{path} is a xacro, and the xacro package is not installed") from exc
    ament_find = substitution._eval_find

    def find(package: str) -> str:
        # xacro's own `find` asks ament's index, which a machine without ROS does not have.
        folder = package_folder(package)
        if folder is not None:
            return str(folder)
        try:
            return ament_find(package)
        except Exception as exc:
            raise UrdfError(
                f"$(find {package}): no folder {package!r} in PINNBOT_URDF_PACKAGE_PATH or "
                "ROS_PACKAGE_PATH (folders separated by ':'), nor an installed ROS package"
            ) from exc

    substitution._eval_find = find
    try:
        # Always pass mappings: xacro keeps its args in module state between calls.
        document = xacro.process_file(str(path), mappings=dict(xacro_args))
    except UrdfError:
        raise
    except Exception as exc:  # xacro raises its own, XML and evaluation errors alike
        cause = exc.__cause__ if isinstance(exc.__cause__, UrdfError) else exc
        raise UrdfError(f"xacro failed on {path}: {cause}") from exc
    finally:
        substitution._eval_find = ament_find
    return document.toprettyxml(indent="  ")


def package_folder(package: str, package_path: Sequence[str] | None = None) -> Path | None:
    """The folder of ROS package `package` in the package path (`PINNBOT_URDF_PACKAGE_PATH`,
    then `ROS_PACKAGE_PATH`), as `package://` finds it; None where there is none."""
    folders = _package_folders() if package_path is None else [f for f in package_path if f]
    for candidate in _package_candidates(package, "", folders):
        if candidate.is_dir():
            return candidate
    return None


def parse_xacro_args(text: str) -> dict[str, str]:
    """`"a:=1 b:=two"` or `"a=1,b=two"` -> {"a": "1", "b": "two"}."""
    args: dict[str, str] = {}
    for item in re.split(r"[,\s]+", text.strip()):
        if not item:
            continue
        separator = ":=" if ":=" in item else "="
        key, found, value = item.partition(separator)
        if not found or not re.fullmatch(r"[A-Za-z_][\w.\-/]*", key):
            raise UrdfError(f"xacro argument {item!r} is not NAME:=VALUE (or NAME=VALUE)")
        args[key] = value
    return args


def load_urdf_arm(
    path: str | Path, tip: str | None = None, xacro_args: Mapping[str, str] | None = None
) -> UrdfArm:
    """The arm of a .urdf or .xacro file; relative mesh paths resolve against its folder."""
    path = Path(path)
    text = read_urdf_text(path, xacro_args)
    return parse_urdf_arm(text, tip, base_dir=path.resolve().parent, name=_file_stem(path))


def _file_stem(path: Path) -> str:
    """The name without .urdf / .xacro: arm.urdf.xacro, arm.urdf and arm.xacro are all "arm"."""
    return path.name.removesuffix(".xacro").removesuffix(".urdf")


def resolve_resource(
    filename: str, base_dir: Path | None, package_path: Sequence[str] | None = None
) -> Path | None:
    """The file a URDF's `filename` (mesh, texture) names, or None if there is none."""
    if filename.startswith("package://"):
        package, _, rest = filename[len("package://") :].partition("/")
        folders = _package_folders() if package_path is None else [f for f in package_path if f]
        for candidate in _package_candidates(package, rest, folders):
            if candidate.is_file():
                return candidate
        # Then as PyBullet reads it, beside the file: `package://meshes/...` in its own Panda.
        beside = Path(base_dir) / package / rest if base_dir is not None else None
        return beside if beside is not None and beside.is_file() else None
    if filename.startswith("file://"):
        path = Path(unquote(urlparse(filename).path))
    else:
        path = Path(filename)
        if not path.is_absolute():
            if base_dir is None:
                return None  # text from elsewhere: nothing to resolve a relative path against
            path = Path(base_dir) / path
    return path if path.is_file() else None


def _package_folders() -> list[str]:
    """Read now, not at import: a test or launcher may set the variables after."""
    folders: list[str] = []
    for variable in PACKAGE_PATH_VARIABLES:
        folders += [f for f in os.environ.get(variable, "").split(":") if f]
    return folders


def _package_candidates(package: str, rest: str, folders: Sequence[str]):
    for folder in map(Path, folders):
        yield folder / package / rest
        if folder.name == package:  # ROS_PACKAGE_PATH entries are often the package itself
            yield folder / rest
        # A workspace (ws/src/pkg, ws/src/repo/pkg): only folders that are ROS packages.
        for pattern in (f"*/{package}", f"*/*/{package}"):
            for found in sorted(folder.glob(pattern)):
                if (found / "package.xml").is_file():
                    yield found / rest
