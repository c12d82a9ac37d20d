# Real hardware instead of the simulated lab: a Kinova Gen3 on the network and a Schunk SDH
# with its DSACON32m tactile controller on two serial ports; no world, no trials service.
#
#   COMPOSE_PROFILES=hardware KORTEX_IP=192.168.1.10 SDH_PORT=/dev/ttyUSB0 \
#     SDH_TACTILE_PORT=/dev/ttyUSB1 docker-compose -f compose.yaml -f compose.hardware.yaml up
#
# Environment (or .env), besides compose.yaml's:
#   KORTEX_IP, KORTEX_USER, KORTEX_PASSWORD   the Gen3's address and login
#   KORTEX_RTSP_PORT      its vision module's RTSP port (554)
#   KORTEX_CALIBRATION    a calibration JSON to use instead of the arm's own (none)
#   HANDOVER_HW_ARM       the arm backend: kortex (a Gen3 through kortex_api), or ros2 (any
#                         ROS 2 arm over rmw_zenoh; ROS_ZENOH_CONNECT names its router)
#   SDH_PORT, SDH_TACTILE_PORT   the host's serial devices of the hand and of its tactile
#                         controller (/dev/ttyUSB0, /dev/ttyUSB1), passed into the container
#                         as /dev/sdh and /dev/sdh-tactile
#   HANDOVER_CLOCK_DRIFT  fusion's --clock-drift (0.001: a real arm's clock keeps real time)
#   ROS_WRENCH_TOPIC      a ROS 2 arm's wrist F/T sensor's WrenchStamped topic (none), e.g.
#                         /force_torque_sensor_broadcaster/wrench: published as Wrench/1
#   HANDOVER_PUSH_GUARD_SOURCE   torques (the default), or wrench: fusion's push guard reads
#                         that sensor (docs/hardware.md, step 4)
#   SDH_LINK, SDH_TACTILE_LINK   what the gripper opens inside the container: those devices
#                         (the default), or tcp:HOST:PORT for a serial-to-Ethernet bridge
#
# The kortex arm needs Kinova's kortex_api wheel (not on PyPI: put it in docker/wheels/ and
# add it to the build). compose.emulated.yaml runs this same file against the emulators of
# the simulated lab (tests/test_stack.py does, in CI).

services:
  robot_bridge:
    command: ["robot_bridge", "--arm", "${HANDOVER_HW_ARM:-kortex}", "--camera", "kortex",
              "--ros-wrench-topic", "${ROS_WRENCH_TOPIC:-}"]
    environment:
      HANDOVER_ROBOT: ${HANDOVER_ROBOT:-gen3}
      HANDOVER_CONNECT: ${HANDOVER_CONNECT:-tcp/router:7447}
      KORTEX_IP: ${KORTEX_IP:-192.168.1.10}
      KORTEX_USER: ${KORTEX_USER:-admin}
      KORTEX_PASSWORD: ${KORTEX_PASSWORD:-admin}
      KORTEX_RTSP_PORT: ${KORTEX_RTSP_PORT:-554}
      KORTEX_CALIBRATION: ${KORTEX_CALIBRATION:-}
      ROS_ZENOH_CONNECT: ${ROS_ZENOH_CONNECT:-}

  gripper:
    command: ["gripper", "--hand", "sdh"]
    environment:
      SDH_PORT: ${SDH_LINK:-/dev/sdh}
      SDH_TACTILE_PORT: ${SDH_TACTILE_LINK:-/dev/sdh-tactile}
    devices:
      - "${SDH_PORT:-/dev/ttyUSB0}:/dev/sdh"
      - "${SDH_TACTILE_PORT:-/dev/ttyUSB1}:/dev/sdh-tactile"

  fusion:
    # The arm's stamps keep real time (the bridge stamps on arrival), so joint states whose
    # delivery keeps growing are queued on the link or behind fusion, not a slow simulated
    # clock. 0.001 s/s is twice the most NTP slews a clock (500 ppm); 0.05 let an overloaded
    # fusion release on evidence 1.6 s old (docs/reliability.md).
    command: ["fusion", "--policy", "${HANDOVER_POLICY:-fusion}", "--clock-drift", "${HANDOVER_CLOCK_DRIFT:-0.001}", "--push-guard-source", "${HANDOVER_PUSH_GUARD_SOURCE:-torques}"]
