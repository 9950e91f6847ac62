# Source this file (bash or zsh) for a shell with the delfly-ssl workspace on its paths:
#   source env.sh
# It activates .venv (the ROS 2 Jazzy prefix made by tools/setup), overlays install/, picks
# Fast DDS and puts the project's `delfly` command on PATH.
if [ -n "${BASH_SOURCE[0]:-}" ]; then _delfly_env="${BASH_SOURCE[0]}"; else _delfly_env="$0"; fi
DELFLY_REPO=$(cd "$(dirname "$_delfly_env")" && pwd)
export DELFLY_REPO
unset _delfly_env
if [ ! -x "$DELFLY_REPO/.venv/bin/python" ] || [ ! -f "$DELFLY_REPO/install/local_setup.bash" ]; then
  echo "env.sh: the workspace is not set up yet; run $DELFLY_REPO/tools/setup first" >&2
  return 1 2>/dev/null || exit 1
fi
# The activate and colcon scripts read unset variables: relax `set -u` while they run.
case $- in *u*) _delfly_nounset=1; set +u ;; *) _delfly_nounset= ;; esac
# shellcheck disable=SC1091
. "$DELFLY_REPO/.venv/bin/activate"
export AMENT_PREFIX_PATH="$DELFLY_REPO/.venv${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
export CMAKE_PREFIX_PATH="$DELFLY_REPO/.venv${CMAKE_PREFIX_PATH:+:$CMAKE_PREFIX_PATH}"
# shellcheck disable=SC1091
. "$DELFLY_REPO/install/local_setup.bash"
export RMW_IMPLEMENTATION="${RMW_IMPLEMENTATION:-rmw_fastrtps_cpp}"
# numpy's BLAS in one thread per process: the nodes multiply small matrices, and a threaded
# product waits for cores the other nodes hold. Measured on this 2-core machine under load: a
# 64-sample insert into the clustered store took 48-55 ms with threaded BLAS and 1.5 ms with
# one thread, as on an idle machine. Set them yourself to override.
export OPENBLAS_NUM_THREADS="${OPENBLAS_NUM_THREADS:-1}"
export OMP_NUM_THREADS="${OMP_NUM_THREADS:-1}"
case ":$PATH:" in *":$DELFLY_REPO/tools/bin:"*) ;; *) export PATH="$DELFLY_REPO/tools/bin:$PATH" ;; esac
if [ -n "$_delfly_nounset" ]; then set -u; fi
unset _delfly_nounset
