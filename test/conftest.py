"""Session-wide test set-up shared by the whole suite.

Owns: the test session's ROS_DOMAIN_ID (random in 1..101, held with a lock file so two
test sessions on this machine never share one), ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
(DDS traffic stays on this host) and a ROS_HOME of its own, put into os.environ at import
time so every subprocess inherits them; the fixtures `ros_env` and `repo_root`; the `ros` marker.

A `ros` test is skipped when rclpy cannot be imported, with the import error as the
reason -- except when AXBYCZ_REQUIRE_ROS=1 (set by `make test`), where that is an error:
in `make test` nothing may be skipped for want of ROS.
"""
from __future__ import annotations

import os
import tempfile
from pathlib import Path

import pytest

from axbycz_calib.ros.domain import claim_domain

REPO_ROOT = Path(__file__).resolve().parent.parent
_DOMAIN_RANGE = range(1, 102)  # 1..101: valid with Fast DDS' default port mapping on Linux


_forced = os.environ.get("AXBYCZ_TEST_DOMAIN_ID")  # a given id, no lock taken
ROS_DOMAIN_ID, _domain_lock = claim_domain(_DOMAIN_RANGE, int(_forced) if _forced else None)
os.environ["ROS_DOMAIN_ID"] = str(ROS_DOMAIN_ID)
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
# The node's default samples and result files live under $ROS_HOME: never the user's ~/.ros.
os.environ["ROS_HOME"] = tempfile.mkdtemp(prefix="axbycz_test_ros_home_")


def _rclpy_import_error() -> str | None:
    try:
        import rclpy  # noqa: F401
    except Exception as exc:  # ImportError, or a missing shared library (OSError)
        return f"{type(exc).__name__}: {exc}"
    return None


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "ros: needs rclpy (real DDS, separate processes)")


def pytest_report_header(config: pytest.Config) -> str:
    return (f"ROS_DOMAIN_ID={ROS_DOMAIN_ID} "
            f"ROS_AUTOMATIC_DISCOVERY_RANGE={os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE']}")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    ros_items = [item for item in items if item.get_closest_marker("ros")]
    if not ros_items:
        return
    error = _rclpy_import_error()
    if error is None:
        return
    if os.environ.get("AXBYCZ_REQUIRE_ROS") == "1":
        raise pytest.UsageError(
            f"AXBYCZ_REQUIRE_ROS=1 but rclpy cannot be imported ({error}); "
            f"{len(ros_items)} ros tests would be skipped")
    skip = pytest.mark.skip(reason=f"rclpy not importable: {error}")
    for item in ros_items:
        item.add_marker(skip)


@pytest.fixture
def ros_env() -> dict[str, str]:
    """A copy of os.environ for subprocesses: this session's domain, localhost-only DDS,
    unbuffered Python output. Mutate freely; it is a fresh copy per test."""
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(ROS_DOMAIN_ID)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["PYTHONUNBUFFERED"] = "1"
    return env


@pytest.fixture(scope="session")
def repo_root() -> Path:
    """The repository's top folder (where setup.py and package.xml are)."""
    return REPO_ROOT
