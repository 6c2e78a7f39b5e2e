#!/usr/bin/env bash
# Download the wheels a GPU run needs into .whl/, at the versions of requirements-lock.txt, so a
# device run simulates with the same MuJoCo / MJX as the tests. Wraps ../shared/tools/device_wheels.sh,
# which pins older defaults unless a package is named.
#   bash benchmarks/device_wheels.sh            physics, experts, policy training
#   bash benchmarks/device_wheels.sh factory    also what the factory and the CLI import
#   bash benchmarks/device_wheels.sh camera     the factory's, plus the LeRobot camera export's (benchmarks/camera_export.py)
set -euo pipefail
cd "$(git rev-parse --show-toplevel)"
pin() { grep -iE "^$1==" requirements-lock.txt | head -1 || { echo "device_wheels: $1 not in requirements-lock.txt" >&2; exit 2; }; }
pkgs=("$(pin mujoco)" "$(pin mujoco-core)" "$(pin mujoco-mjx)" "$(pin trimesh)" "$(pin glfw)" "$(pin PyOpenGL)")
if [ "${1:-}" = factory ] || [ "${1:-}" = camera ]; then
  for p in mcap zstandard lz4 foxglove-schemas-protobuf protobuf tyro docstring_parser typeguard pillow; do pkgs+=("$(pin "$p")"); done
fi
if [ "${1:-}" = camera ]; then
  for p in av pyarrow tqdm; do pkgs+=("$(pin "$p")"); done
fi
bash ../shared/tools/device_wheels.sh "${pkgs[@]}"
