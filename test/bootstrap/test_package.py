"""The package is what `ros2 run` and rosdep expect: colcon-built layout, manifest, dependencies."""

import ast
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
VENV_PREFIX = Path(sys.prefix)


def declared_console_scripts() -> dict[str, str]:
    """name -> 'module:function', read from setup.py's CONSOLE_SCRIPTS list without running it."""
    tree = ast.parse((REPO / "setup.py").read_text())
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(
            isinstance(t, ast.Name) and t.id == "CONSOLE_SCRIPTS" for t in node.targets
        ):
            entries = ast.literal_eval(node.value)
            return dict(tuple(p.strip() for p in e.split("=", 1)) for e in entries)
    raise AssertionError("setup.py has no CONSOLE_SCRIPTS list")


@pytest.fixture(scope="module")
def colcon_install(tmp_path_factory) -> Path:
    """`colcon build` of the package into a fresh workspace; returns the package's install prefix."""
    ws = tmp_path_factory.mktemp("colcon_ws")
    colcon = Path(sys.executable).with_name("colcon")
    result = subprocess.run(
        [str(colcon), "--log-base", str(ws / "log"), "build", "--paths", str(REPO),
         "--build-base", str(ws / "build"), "--install-base", str(ws / "install")],
        cwd=ws, capture_output=True, text=True, timeout=240,
    )
    assert result.returncode == 0, result.stdout[-4000:] + result.stderr[-4000:]
    return ws / "install" / "trpl_ros"


def test_ament_index_lists_the_package(colcon_install):
    code = (
        "from ament_index_python.packages import get_package_prefix, get_package_share_directory;"
        "print(get_package_prefix('trpl_ros')); print(get_package_share_directory('trpl_ros'))"
    )
    env = dict(os.environ, AMENT_PREFIX_PATH=str(colcon_install))
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    prefix, share = out.stdout.split()
    assert Path(prefix) == colcon_install
    assert (Path(share) / "package.xml").read_text() == (REPO / "package.xml").read_text()


def test_every_console_script_is_where_ros2_run_looks(colcon_install):
    scripts = declared_console_scripts()
    lib = colcon_install / "lib" / "trpl_ros"
    for name in scripts:
        exe = lib / name
        assert exe.is_file(), f"{name} missing under {lib}"
        assert os.access(exe, os.X_OK), f"{exe} is not executable"
    installed = {p.name for p in lib.iterdir()} if lib.exists() else set()
    assert installed == set(scripts), f"installed {sorted(installed)} != declared {sorted(scripts)}"


def test_console_script_targets_import(colcon_install):
    """Each entry point names a module and a callable that exist (a typo fails here, not at `ros2 run`)."""
    for name, target in declared_console_scripts().items():
        module, func = target.split(":")
        code = f"import importlib; m = importlib.import_module({module!r}); assert callable(m.{func})"
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
        assert out.returncode == 0, f"{name} = {target}: {out.stderr[-2000:]}"


def test_share_folders_installed(colcon_install):
    share = colcon_install / "share" / "trpl_ros"
    for folder in ("config", "msg_schemas", "launch"):
        files = [p for p in (REPO / folder).rglob("*") if p.is_file() and "__pycache__" not in p.parts]
        for f in files:
            assert (share / f.relative_to(REPO)).is_file(), f"{f.relative_to(REPO)} not installed"
    marker = colcon_install / "share" / "ament_index" / "resource_index" / "packages" / "trpl_ros"
    assert marker.is_file()


def test_package_xml_parses_with_catkin_pkg():
    from catkin_pkg.package import parse_package

    pkg = parse_package(str(REPO / "package.xml"))  # validates, incl. the maintainer e-mail
    assert pkg.name == "trpl_ros"
    assert pkg.package_format == 3
    assert pkg.get_build_type() == "ament_python"
    assert "python3-pytest" in {d.name for d in pkg.test_depends}


def ros_packages_known_here() -> set[str]:
    """Names of the ROS packages installed in this environment (their ament index markers)."""
    index = VENV_PREFIX / "share" / "ament_index" / "resource_index" / "packages"
    names = {p.name for p in index.iterdir()}
    assert {"rclpy", "sensor_msgs", "std_msgs"} <= names, f"unexpected ament index at {index}"
    return names


def imported_top_level_modules(root: Path) -> set[str]:
    found = set()
    for path in root.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.Import):
                found |= {a.name.split(".")[0] for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                found.add(node.module.split(".")[0])
    return found


def test_exec_depends_cover_every_ros_import():
    from catkin_pkg.package import parse_package

    pkg = parse_package(str(REPO / "package.xml"))
    exec_deps = {d.name for d in pkg.exec_depends}
    ros_imports = imported_top_level_modules(REPO / "trpl_ros") & ros_packages_known_here()
    missing = ros_imports - exec_deps
    assert not missing, f"trpl_ros imports ROS packages missing from package.xml exec_depend: {sorted(missing)}"
    required = {"rclpy", "std_msgs", "sensor_msgs", "trajectory_msgs", "rosgraph_msgs", "std_srvs",
                "builtin_interfaces"}
    assert required <= exec_deps
