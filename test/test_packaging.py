"""Packaging tests: the ROS side of the install, for real.

Owns two checks that the unit tests cannot make:
- `colcon build` (colcon from PyPI) of this package in a scratch workspace puts every
  console script where `ros2 run` looks (install/axbycz_calib/lib/axbycz_calib/), registers
  the package in the ament index, and installs package.xml and config/calibration.yaml
  where `ament_index_python.get_package_share_directory` finds them;
- tf2_msgs/msg/TFMessage (a real ROS install's, or the overlay tools/build_tf2_msgs.sh
  builds for a pip venv) imports in a fresh process, has Jazzy's type hash, and goes over
  real DDS from one process to another on a transient-local topic, as /tf_static does.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))
import deploy_helpers

PACKAGE = "axbycz_calib"
# setup.py's console_scripts: name -> module that must provide main().
CONSOLE_SCRIPTS = {
    "calibration_node": "axbycz_calib.ros",
    "axbycz_publish": "axbycz_calib.ros",
    "axbycz_offline": "axbycz_calib.apps.offline_args",
    "axbycz_simulate": "axbycz_calib.apps.simulate",
    "axbycz_benchmark": "axbycz_calib.apps.benchmark",
}
# `ros2 topic info -v /tf` on ROS 2 Jazzy: the hash a real tf2_ros peer announces.
JAZZY_TFMESSAGE_HASH = "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087"
# Bounds for waiting on other processes; never asserted as timings.
PROCESS_TIMEOUT_S = 120.0


def _colcon() -> list[str]:
    exe = Path(sys.executable).parent / "colcon"
    if exe.exists():
        return [str(exe)]
    found = shutil.which("colcon")
    if found is None:
        pytest.fail("colcon not found next to the test's Python nor on PATH "
                    "(make venv installs colcon-common-extensions)")
    return [found]


@pytest.fixture(scope="module")
def colcon_install(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """colcon-build a copy of the package in a scratch workspace (once per session, shared
    with the ros2 launch tests); return its install base."""
    return deploy_helpers.colcon_build(tmp_path_factory)


def test_console_scripts_installed_where_ros2_run_looks(colcon_install: Path) -> None:
    libexec = colcon_install / PACKAGE / "lib" / PACKAGE
    assert libexec.is_dir(), f"{libexec} missing: setup.cfg's install_scripts not honoured"
    present = sorted(p.name for p in libexec.iterdir() if p.is_file())
    missing = sorted(set(CONSOLE_SCRIPTS) - set(present))
    assert missing == [], f"console scripts missing from {libexec}: {missing} (found {present})"
    for name in CONSOLE_SCRIPTS:
        script = libexec / name
        assert os.access(script, os.X_OK), f"{script} is not executable"
        first_line = script.read_text().splitlines()[0]
        assert first_line.startswith("#!"), f"{script}: no shebang"
        interpreter = first_line[2:].split()[0]
        assert Path(interpreter).exists(), f"{script}: interpreter {interpreter} does not exist"
        assert f"'{name}'" in script.read_text(), f"{script} does not load entry point {name}"


def test_entry_points_resolve_to_the_colcon_install(colcon_install: Path) -> None:
    """Each entry point names module:main and loads from the colcon install tree (not from
    the source checkout or the editable venv install)."""
    site = next((colcon_install / PACKAGE / "lib").glob("python3*/site-packages"))
    code = textwrap.dedent("""
        import json, sys
        from importlib.metadata import distribution
        dist = distribution("axbycz_calib")
        eps = {ep.name: ep.value for ep in dist.entry_points if ep.group == "console_scripts"}
        loaded = {}
        for name in json.loads(sys.argv[1]):
            fn = dist.entry_points[name].load()
            loaded[name] = [sys.modules[fn.__module__].__file__, callable(fn)]
        print(json.dumps({"eps": eps, "loaded": loaded}))
    """)
    existing = list(CONSOLE_SCRIPTS)
    env = dict(os.environ, PYTHONPATH=f"{site}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")
    # cwd outside the repo so the checkout's axbycz_calib/ cannot shadow the install.
    proc = subprocess.run([sys.executable, "-c", code, json.dumps(existing)], cwd=colcon_install,
                          env=env, capture_output=True, text=True, timeout=PROCESS_TIMEOUT_S)
    assert proc.returncode == 0, f"loading entry points failed:\n{proc.stderr[-3000:]}"
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["eps"] == {name: f"{mod}:{'publish_main' if name == 'axbycz_publish' else 'main'}"
                          for name, mod in CONSOLE_SCRIPTS.items()}
    for name, (module_file, is_callable) in out["loaded"].items():
        assert Path(module_file).resolve().is_relative_to(site.resolve()), (
            f"{name} loaded {module_file}, outside the colcon install {site}")
        assert is_callable, f"{name}: entry point is not callable"


def test_ament_index_finds_package_share(colcon_install: Path) -> None:
    prefix = colcon_install / PACKAGE
    marker = prefix / "share" / "ament_index" / "resource_index" / "packages" / PACKAGE
    assert marker.is_file(), f"ament index marker {marker} not installed"
    code = textwrap.dedent("""
        import json, os
        import xml.etree.ElementTree as ET
        import yaml
        from ament_index_python.packages import get_package_prefix, get_package_share_directory
        share = get_package_share_directory("axbycz_calib")
        cfg = os.path.join(share, "config", "calibration.yaml")
        with open(cfg) as f:
            params = yaml.safe_load(f)
        print(json.dumps({
            "prefix": get_package_prefix("axbycz_calib"),
            "share": share,
            "name": ET.parse(os.path.join(share, "package.xml")).getroot().findtext("name"),
            "build_type": ET.parse(os.path.join(share, "package.xml")).getroot()
                .findtext("export/build_type"),
            "config_is_mapping": isinstance(params, dict),
        }))
    """)
    env = dict(os.environ, AMENT_PREFIX_PATH=str(prefix))
    proc = subprocess.run([sys.executable, "-c", code], cwd=colcon_install, env=env,
                          capture_output=True, text=True, timeout=PROCESS_TIMEOUT_S)
    assert proc.returncode == 0, f"ament_index lookup failed:\n{proc.stderr[-3000:]}"
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert Path(out["prefix"]) == prefix
    assert Path(out["share"]) == prefix / "share" / PACKAGE
    assert out["name"] == PACKAGE
    assert out["build_type"] == "ament_python"
    assert out["config_is_mapping"] is True


def test_launch_files_installed_in_share(colcon_install: Path) -> None:
    """calibrate.launch.py and publish.launch.py where `ros2 launch axbycz_calib FILE` looks,
    each with its documented arguments."""
    share = colcon_install / PACKAGE / "share" / PACKAGE / "launch"
    found = sorted(p.name for p in share.glob("*.launch.py"))
    assert found == ["calibrate.launch.py", "publish.launch.py"], found
    text = {name: (share / name).read_text() for name in found}
    for arg in ("params_file", "namespace", "use_sim_time"):
        assert f'DeclareLaunchArgument("{arg}"' in text["calibrate.launch.py"]
    for arg in ("result", "publish", "namespace"):
        assert f'DeclareLaunchArgument("{arg}"' in text["publish.launch.py"]
    assert 'executable="axbycz_publish"' in text["publish.launch.py"]


def test_rviz_config_installed_in_share(colcon_install: Path) -> None:
    """rviz/calibration.rviz in share/ (issue 12): TF, the samples markers and the three
    latched result topics, all transient-local where the node latches them."""
    path = colcon_install / PACKAGE / "share" / PACKAGE / "rviz" / "calibration.rviz"
    assert path.is_file(), sorted(p.name for p in (colcon_install / PACKAGE / "share" / PACKAGE).iterdir())
    doc = yaml.safe_load(path.read_text())
    displays = doc["Visualization Manager"]["Displays"]
    classes = [d["Class"] for d in displays]
    assert "rviz_default_plugins/TF" in classes and "rviz_default_plugins/MarkerArray" in classes
    topics = {d["Topic"]["Value"]: d["Topic"]["Durability Policy"] for d in displays if "Topic" in d}
    assert topics == {f"/axbycz_calibration/{t}": "Transient Local"
                      for t in ("samples_markers", "robot_robot", "hand_eye", "tool_flange")}


# --- dependencies: package.xml against setup.py --------------------------------------------

#: pip name in setup.py's install_requires -> its rosdep key.
ROSDEP_KEYS = {"numpy": "python3-numpy", "scipy": "python3-scipy", "pyyaml": "python3-yaml",
               "matplotlib": "python3-matplotlib", "tqdm": "python3-tqdm", "rosbags": "python3-rosbags-pip",
               # test extra
               "pytest": "python3-pytest", "hypothesis": "python3-hypothesis",
               "opencv-python-headless": "python3-opencv"}
#: Import name -> distribution, where they differ ('compression': the standard library's from 3.14).
IMPORT_DIST = {"yaml": "pyyaml", "backports": "backports.zstd", "cv2": "opencv-python-headless", "compression": None}


def _extra(repo_root: Path, name: str) -> list[str]:
    import ast

    tree = ast.parse((repo_root / "setup.py").read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.keyword) and node.arg == "extras_require":
            return list(ast.literal_eval(node.value)[name])
    raise AssertionError("setup.py has no extras_require")


def _install_requires(repo_root: Path) -> list[str]:
    import ast

    tree = ast.parse((repo_root / "setup.py").read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.keyword) and node.arg == "install_requires":
            return [ast.literal_eval(e) for e in node.value.elts]  # type: ignore[attr-defined]
    raise AssertionError("setup.py has no install_requires")


def test_package_xml_and_setup_py_name_the_same_dependencies(repo_root: Path) -> None:
    """Every install_requires entry is in package.xml: as an exec_depend rosdep key, or, for
    the packages rosdep has no key for, in its "pip (no rosdep key):" comment with the same
    version bounds; and package.xml names no python3-* key setup.py lacks."""
    import re
    import xml.etree.ElementTree as ET

    text = (repo_root / "package.xml").read_text()
    root = ET.fromstring(text)
    exec_keys = {e.text.strip() for e in root.iter("exec_depend") if e.text}
    m = re.search(r"pip \(no rosdep key\):([^\n]*)", text)
    assert m, "package.xml: no 'pip (no rosdep key): ...' comment"
    keyless = set(m.group(1).split())
    requires = _install_requires(repo_root)
    names = {re.split(r"[<>=!~ ]", r, maxsplit=1)[0].lower(): r for r in requires}
    for name, req in names.items():
        if name in ROSDEP_KEYS:
            assert ROSDEP_KEYS[name] in exec_keys, f"package.xml lacks <exec_depend>{ROSDEP_KEYS[name]}</exec_depend>"
        else:
            assert req in keyless, f"package.xml's pip comment lacks {req!r} (has {sorted(keyless)})"
    py_keys = {k for k in exec_keys if k.startswith("python3-")}
    assert py_keys == {ROSDEP_KEYS[n] for n in names if n in ROSDEP_KEYS}, py_keys
    assert keyless == {names[n] for n in names if n not in ROSDEP_KEYS}
    # a keyed dependency keeps setup.py's version bounds
    rosbags = next(e for e in root.iter("exec_depend") if e.text == "python3-rosbags-pip")
    assert (rosbags.get("version_gte"), rosbags.get("version_lt")) == ("0.11.9", "0.12"), rosbags.attrib
    # what `colcon test` needs: setup.py's test extra, as test_depend keys or in their pip comment
    test_keys = {e.text.strip() for e in root.iter("test_depend") if e.text}
    m = re.search(r"test, pip \(no rosdep key\):([^\n]*)", text)
    assert m, "package.xml: no 'test, pip (no rosdep key): ...' comment"
    test_keyless = set(m.group(1).split())
    for req in _extra(repo_root, "test"):
        assert (ROSDEP_KEYS.get(req) in test_keys) or req in test_keyless, f"package.xml lacks test dependency {req}"
    for ros_pkg in ("rclpy", "geometry_msgs", "std_srvs", "diagnostic_msgs", "tf2_msgs", "rcl_interfaces"):
        assert ros_pkg in exec_keys, ros_pkg
    assert "launch_ros" in exec_keys and "ros2launch" in exec_keys  # the launch files


def test_every_third_party_import_is_declared(repo_root: Path) -> None:
    """Each package the installed code imports is in install_requires or is a ROS package of
    package.xml (lz4 and backports.zstd were imported without being declared)."""
    import ast
    import re
    import xml.etree.ElementTree as ET

    ros = {e.text.strip() for e in ET.parse(repo_root / "package.xml").getroot().iter("exec_depend")
           if e.text and not e.text.startswith("python3-")}
    declared = {re.split(r"[<>=!~ ;]", r, maxsplit=1)[0].lower() for r in _install_requires(repo_root)}
    missing = {}
    for path in (repo_root / PACKAGE).rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module] if isinstance(node, ast.ImportFrom) and node.module and not node.level
                     else [])
            for name in names:
                top = name.split(".")[0]
                if top in sys.stdlib_module_names or top == PACKAGE or top in ros:
                    continue
                dist = IMPORT_DIST.get(top, top)
                if dist is not None and dist.lower() not in declared:
                    missing.setdefault(dist, str(path.relative_to(repo_root)))
    assert not missing, f"imported but not in setup.py's install_requires: {missing}"


# --- tf2_msgs over real DDS -------------------------------------------------------------

_PUBLISHER = textwrap.dedent("""
    import sys
    import rclpy
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from geometry_msgs.msg import TransformStamped
    from tf2_msgs.msg import TFMessage

    rclpy.init()
    node = rclpy.create_node("axbycz_test_tf_publisher")
    qos = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                     reliability=ReliabilityPolicy.RELIABLE)
    pub = node.create_publisher(TFMessage, sys.argv[1], qos)
    msg = TFMessage()
    for i, (parent, child) in enumerate([("sensor_base", "marker_base"), ("sensor_hand", "eye")]):
        t = TransformStamped()
        t.header.frame_id, t.child_frame_id = parent, child
        t.header.stamp.sec = 1700000000 + i
        t.transform.translation.x = 0.125 * (i + 1)
        t.transform.translation.z = -0.5
        t.transform.rotation.z, t.transform.rotation.w = 0.6, 0.8
        msg.transforms.append(t)
    pub.publish(msg)
    print("published", flush=True)
    sys.stdin.read()   # stay up (latched sample held) until the test closes stdin
    node.destroy_node()
    rclpy.shutdown()
""")

_SUBSCRIBER = textwrap.dedent("""
    import json, sys, time
    import rclpy
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from tf2_msgs.msg import TFMessage

    topic, deadline = sys.argv[1], time.monotonic() + float(sys.argv[2])
    rclpy.init()
    node = rclpy.create_node("axbycz_test_tf_late_joiner")
    qos = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                     reliability=ReliabilityPolicy.RELIABLE)
    got = []
    node.create_subscription(TFMessage, topic, got.append, qos)
    while not got and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.1)
    infos = node.get_publishers_info_by_topic(topic)
    out = {
        "received": len(got),
        "transforms": [
            {"parent": t.header.frame_id, "child": t.child_frame_id,
             "sec": t.header.stamp.sec, "x": t.transform.translation.x,
             "z": t.transform.translation.z, "qz": t.transform.rotation.z,
             "qw": t.transform.rotation.w}
            for t in (got[0].transforms if got else [])
        ],
        "publisher_types": [i.topic_type for i in infos],
        "publisher_hashes": [str(i.topic_type_hash) for i in infos],
    }
    print(json.dumps(out), flush=True)
    node.destroy_node()
    rclpy.shutdown()
""")


@pytest.mark.ros
def test_tf2_msgs_importable_in_fresh_process(ros_env: dict[str, str]) -> None:
    """A fresh process (environment of tools/env.sh, as `make test` runs) imports TFMessage
    and loads its C type support (what publishing needs)."""
    code = textwrap.dedent("""
        import json
        import tf2_msgs
        from tf2_msgs.msg import TFMessage
        TFMessage.__class__.__import_type_support__()
        print(json.dumps({"file": tf2_msgs.__file__, "fields": TFMessage.get_fields_and_field_types()}))
    """)
    proc = subprocess.run([sys.executable, "-c", code], env=ros_env, capture_output=True,
                          text=True, timeout=PROCESS_TIMEOUT_S)
    assert proc.returncode == 0, (
        "tf2_msgs not importable in a fresh process (make overlay builds it; tools/env.sh "
        f"puts it on the paths):\n{proc.stderr[-3000:]}")
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["fields"] == {"transforms": "sequence<geometry_msgs/TransformStamped>"}


@pytest.mark.ros
def test_tfmessage_transient_local_between_processes(ros_env: dict[str, str]) -> None:
    """Publisher process latches one TFMessage; a subscriber process started afterwards
    (a late joiner, like a tf listener) receives it over DDS, field for field."""
    topic = f"/axbycz_test/tf_static_{os.getpid()}"
    pub = subprocess.Popen([sys.executable, "-c", _PUBLISHER, topic], env=ros_env,
                           stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True)
    try:
        line = pub.stdout.readline()
        assert line.strip() == "published", (
            f"publisher did not start: {line!r}\n{pub.stderr.read() if pub.poll() is not None else ''}")
        sub = subprocess.run([sys.executable, "-c", _SUBSCRIBER, topic, str(PROCESS_TIMEOUT_S / 2)],
                             env=ros_env, capture_output=True, text=True,
                             timeout=PROCESS_TIMEOUT_S)
    finally:
        pub.stdin.close()
        try:
            pub.wait(timeout=30)
        except subprocess.TimeoutExpired:
            pub.kill()
            pub.wait()
    assert sub.returncode == 0, f"subscriber failed:\n{sub.stderr[-3000:]}"
    out = json.loads(sub.stdout.strip().splitlines()[-1])
    assert out["received"] == 1, f"late joiner got {out['received']} messages on {topic}"
    assert out["transforms"] == [
        {"parent": "sensor_base", "child": "marker_base", "sec": 1700000000,
         "x": 0.125, "z": -0.5, "qz": 0.6, "qw": 0.8},
        {"parent": "sensor_hand", "child": "eye", "sec": 1700000001,
         "x": 0.25, "z": -0.5, "qz": 0.6, "qw": 0.8},
    ]
    assert out["publisher_types"] == ["tf2_msgs/msg/TFMessage"]
    assert out["publisher_hashes"] == [JAZZY_TFMESSAGE_HASH]
    assert pub.returncode == 0, f"publisher exited {pub.returncode}: {pub.stderr.read()[-3000:]}"


def test_calibration_node_without_rclpy_says_so_in_one_line() -> None:
    """Where rclpy cannot be imported (a pip install without the [ros] extra), the console
    script answers with one line and exit 2, not an import traceback."""
    code = "import sys; sys.modules['rclpy'] = None; from axbycz_calib.ros import main; sys.exit(main())"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=PROCESS_TIMEOUT_S)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [proc.stderr.strip()]
    assert proc.stderr.startswith("calibration_node: error: rclpy cannot be imported (ModuleNotFoundError")


# --- tools/env.sh and the Makefile ------------------------------------------------------------

def test_env_sh_leaves_dds_discovery_to_ros_and_make_keeps_its_own_runs_local(repo_root: Path) -> None:
    """A user sourcing tools/env.sh for the overlay discovers as ROS does by default (the
    drivers on the robot PC); `make test`, `make demo` and `make bench` stay on this host."""
    env = {k: v for k, v in os.environ.items() if k != "ROS_AUTOMATIC_DISCOVERY_RANGE"}
    r = subprocess.run(["bash", "-c", '. tools/env.sh; echo "range=${ROS_AUTOMATIC_DISCOVERY_RANGE-unset}"'],
                       cwd=repo_root, env=env, capture_output=True, text=True, timeout=60)
    assert r.stdout.strip() == "range=unset", r.stdout + r.stderr
    for target in ("test", "demo", "bench"):
        r = subprocess.run(["make", "-n", "-o", "venv", "-o", "overlay", "-o", "ros2-tools", "-o", "lint", target],
                           cwd=repo_root, env=env, capture_output=True, text=True, timeout=60)
        line = next(ln for ln in r.stdout.splitlines() if ". tools/env.sh" in ln)
        assert "; export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST;" in line, (target, line)


def test_make_test_runs_ruff_and_mypy_unless_lint_0(repo_root: Path) -> None:
    """`make test` runs `make lint` (ruff over the tree, mypy strict over core, data, io)
    before pytest, whatever make predefines; LINT=0 skips it."""
    def commands(*extra: str) -> list[str]:
        r = subprocess.run(["make", "-n", "-o", "venv", "-o", "overlay", "-o", "ros2-tools", "test", *extra],
                           cwd=repo_root, capture_output=True, text=True, timeout=60)
        assert r.returncode == 0, r.stderr
        return r.stdout.splitlines()

    lines = commands()
    ruff = next(i for i, ln in enumerate(lines) if "/ruff check axbycz_calib test tools" in ln)
    mypy = next(i for i, ln in enumerate(lines) if "/mypy axbycz_calib/core axbycz_calib/data axbycz_calib/io" in ln)
    pytest_line = next(i for i, ln in enumerate(lines) if " -m pytest " in ln)
    assert ruff < pytest_line and mypy < pytest_line
    assert not [ln for ln in commands("LINT=0") if "ruff check" in ln or "/mypy " in ln]


PROGRAMS = ("calibration_node", "axbycz_offline", "axbycz_simulate", "axbycz_publish", "axbycz_benchmark")


def test_docs_run_the_programs_as_a_workspace_finds_them(repo_root: Path) -> None:
    """In a sourced colcon workspace the console scripts are in lib/axbycz_calib, where
    `ros2 run` looks, not on PATH: every command line of the docs runs them through
    `ros2 run axbycz_calib ...` (or the venv's `.venv/bin/...`), never bare."""
    import re

    bare = re.compile(r"^\s*(?:\$\s+|#\s+)?(?:[A-Z_]+=\S+\s+)*(" + "|".join(PROGRAMS) + r")\b(?!:)")
    found = []
    for path in [repo_root / "README.md", *sorted((repo_root / "docs").glob("*.md")),
                 *sorted((repo_root / "config").glob("*.yaml"))]:
        in_code = path.suffix == ".yaml"
        for n, line in enumerate(path.read_text().splitlines(), 1):
            if path.suffix == ".md" and line.lstrip().startswith("```"):
                in_code = not in_code
                continue
            if in_code and bare.match(line):
                found.append(f"{path.relative_to(repo_root)}:{n}: {line.strip()}")
    assert not found, "bare program names where a workspace is meant:\n" + "\n".join(found)
