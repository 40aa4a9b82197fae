# shellcheck shell=bash
# Source me (bash): puts the tf2_msgs overlay built by tools/build_tf2_msgs.sh on the
# search paths. Safe to source twice; changes nothing but environment variables. DDS
# discovery is left as ROS has it (a node here sees the drivers on the robot PC); the
# Makefile keeps `test`, `demo` and `bench` on this machine itself. It sources this file
# for those three.
#
#   AXBYCZ_VENV     venv whose ROS 2 wheels we run on        (default: <repo>/.venv)
#   AXBYCZ_OVERLAY  install prefix of the tf2_msgs overlay   (default: $AXBYCZ_VENV/tf2_msgs_overlay)

_axbycz_root="$(cd "$(dirname "${BASH_SOURCE[0]:-$0}")/.." && pwd)"
export AXBYCZ_VENV="${AXBYCZ_VENV:-$_axbycz_root/.venv}"
export AXBYCZ_OVERLAY="${AXBYCZ_OVERLAY:-$AXBYCZ_VENV/tf2_msgs_overlay}"

# _axbycz_prepend VAR DIR: put DIR first on the colon list VAR unless it is already on it.
_axbycz_prepend() {
  local var="$1" dir="$2" cur
  cur="${!var:-}"
  case ":$cur:" in
    *":$dir:"*) ;;
    *) if [ -n "$cur" ]; then export "$var=$dir:$cur"; else export "$var=$dir"; fi ;;
  esac
}

# The pip ROS wheels install into the venv prefix itself but do not set AMENT_PREFIX_PATH;
# ament_index_python needs it to find their share/ (and ours, in a colcon install).
if [ -d "$AXBYCZ_VENV/share/ament_index" ]; then
  _axbycz_prepend AMENT_PREFIX_PATH "$AXBYCZ_VENV"
fi

if [ -d "$AXBYCZ_OVERLAY" ]; then
  _axbycz_prepend AMENT_PREFIX_PATH "$AXBYCZ_OVERLAY"
  # The typesupport libraries are dlopen()ed by name, so they must be on the loader path;
  # the rclpy wheels' start-up re-exec keeps entries already on LD_LIBRARY_PATH.
  _axbycz_prepend LD_LIBRARY_PATH "$AXBYCZ_OVERLAY/lib"
  for _axbycz_sp in "$AXBYCZ_OVERLAY"/lib/python3*/site-packages; do
    if [ -d "$_axbycz_sp" ]; then _axbycz_prepend PYTHONPATH "$_axbycz_sp"; fi
  done
  unset _axbycz_sp
fi

unset _axbycz_root
unset -f _axbycz_prepend
