# Source from bash at the repository root: the venv plus the colcon install space.
_vlas_root="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
# shellcheck disable=SC1091
source "$_vlas_root/.venv/bin/activate"
if [ -f "$_vlas_root/install/setup.bash" ]; then
  # shellcheck disable=SC1091
  source "$_vlas_root/install/setup.bash"
fi
# Keep DDS discovery on this machine unless the user says otherwise.
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
export RMW_IMPLEMENTATION="${RMW_IMPLEMENTATION:-rmw_fastrtps_cpp}"
unset _vlas_root
