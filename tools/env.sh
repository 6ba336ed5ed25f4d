# Source this to work with the package here:  source tools/env.sh
# It puts the project's virtual environment first, sources the catkin devel
# space, and keeps ROS on loopback (ROS 1 has no authentication).
_usv_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
export PATH="$_usv_root/.venv/bin:/usr/bin:/bin:$PATH"
if [ -f "$_usv_root/build/ws/devel/setup.bash" ]; then
  # shellcheck disable=SC1091
  source "$_usv_root/build/ws/devel/setup.bash"
fi
# Keep the venv ahead of whatever setup.bash prepended.
export PATH="$_usv_root/.venv/bin:$PATH"
export ROS_IP="${ROS_IP:-127.0.0.1}"
export ROS_HOSTNAME="${ROS_HOSTNAME:-localhost}"
export ROS_MASTER_URI="${ROS_MASTER_URI:-http://localhost:11311}"
export ROS_PYTHON_VERSION=3
unset _usv_root
