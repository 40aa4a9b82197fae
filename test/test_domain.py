"""ros.domain: the ROS_DOMAIN_ID claim works whoever ran the tests on this machine before."""

from __future__ import annotations

import os
import subprocess
import sys

from test_offline import _without_dac_override

_CLAIM = ("from axbycz_calib.ros.domain import claim_domain; "
          "d, h = claim_domain(range(1, 4)); print(d, h is not None)")


def _claim(lock_dir) -> tuple[int, bool]:
    r = subprocess.run([*_without_dac_override(), sys.executable, "-c", _CLAIM], capture_output=True, text=True,
                       timeout=120, env=dict(os.environ, AXBYCZ_DOMAIN_LOCK_DIR=str(lock_dir)))
    assert r.returncode == 0, r.stderr
    d, held = r.stdout.split()
    return int(d), held == "True"


def test_a_lock_file_another_user_left_is_locked_read_only(tmp_path):
    """Lock files this user may not write (another user's, mode 644, here 444) still lock."""
    for d in (1, 2, 3):
        (tmp_path / f"axbycz_ros_domain_{d}.lock").write_text("")
        (tmp_path / f"axbycz_ros_domain_{d}.lock").chmod(0o444)
    d, held = _claim(tmp_path)
    assert d in (1, 2, 3) and held


def test_a_new_lock_file_is_shareable(tmp_path):
    d, held = _claim(tmp_path)
    assert held and (tmp_path / f"axbycz_ros_domain_{d}.lock").stat().st_mode & 0o777 == 0o666
