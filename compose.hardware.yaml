# Real hardware instead of the simulated lab: a Kinova Gen3 on the network and a Schunk SDH
# with its DSACON32m tactile controller on two serial ports; no world, no trials service.
#
#   COMPOSE_PROFILES=hardware KORTEX_IP=192.168.1.10 SDH_PORT=/dev/ttyUSB0 \
#     SDH_TACTILE_PORT=/dev/ttyUSB1 docker-compose -f compose.yaml -f compose.hardware.yaml up
#
# The image needs Kinova's kortex_api wheel (not on PyPI: put it in docker/wheels/ and add
# it to the build) and pyserial (the `hardware` extra) for these backends.

services:
  robot_bridge:
    command: ["robot_bridge", "--arm", "kortex", "--camera", "kortex"]
    environment:
      HANDOVER_ROBOT: ${HANDOVER_ROBOT:-gen3}
      HANDOVER_CONNECT: ${HANDOVER_CONNECT:-tcp/router:7447}
      KORTEX_IP: ${KORTEX_IP:-192.168.1.10}
      KORTEX_USER: ${KORTEX_USER:-admin}
      KORTEX_PASSWORD: ${KORTEX_PASSWORD:-admin}

  gripper:
    command: ["gripper", "--hand", "sdh"]
    environment:
      SDH_PORT: ${SDH_PORT:-/dev/ttyUSB0}
      SDH_TACTILE_PORT: ${SDH_TACTILE_PORT:-/dev/ttyUSB1}
    devices:
      - "${SDH_PORT:-/dev/ttyUSB0}:${SDH_PORT:-/dev/ttyUSB0}"
      - "${SDH_TACTILE_PORT:-/dev/ttyUSB1}:${SDH_TACTILE_PORT:-/dev/ttyUSB1}"

  fusion:
    # The arm's stamps keep real time (the bridge stamps on arrival), so joint states whose
    # delivery keeps growing are queued on the link or behind fusion, not a slow simulated
    # clock. 0.001 s/s is twice the most NTP slews a clock (500 ppm); 0.05 let an overloaded
    # fusion release on evidence 1.6 s old (docs/reliability.md).
    command: ["fusion", "--policy", "${HANDOVER_POLICY:-fusion}", "--clock-drift", "0.001"]
