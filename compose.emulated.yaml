# The hardware profile, run against the simulated lab's byte-level emulators in place of the
# devices: compose.hardware.yaml's images and flags as a lab deploys them, pointed by
# compose.emulated.env at an SDH, a DSACON32m, a Gen3 vision module and a ROS 2 arm that
# are the simulated world behind their real protocols (`handover emulate`, docs/sim.md).
#
#   docker-compose --env-file compose.emulated.env \
#     -f compose.yaml -f compose.hardware.yaml -f compose.emulated.yaml up
#
# The world and the trials service are compose.yaml's (the `sim` profile); the robot_bridge,
# the gripper and fusion are compose.hardware.yaml's. The one departure: the arm is the
# ROS 2 path (`--arm ros2`, the Gen3 as ros2_kortex publishes it), since Kinova's own Kortex
# protocol has no emulator here (kortex_api is not on PyPI, and its framing is Kinova's).
#
# The gripper exits when its SDH does not answer a connection, and the bridge when its
# calibration file is not there, as they should with a device that is off; compose restarts
# them. But Docker reports a container that exits as unhealthy, and compose then refuses to
# start `trials` (it failed that way now and then). So the emulators have healthchecks, and
# the gripper and the bridge start once their devices listen, as a lab powers the devices
# first (docs/hardware.md). The checks look for the listening socket and connect to
# nothing: the SDH and DSACON32m emulators serve one client at a time, as a serial line
# does, and a probe's connections would queue up behind the gripper's.

x-emulator: &emulator
  image: ${HANDOVER_IMAGE:-handover:latest}
  init: true
  restart: unless-stopped
  environment:
    HANDOVER_CONNECT: ${HANDOVER_CONNECT:-tcp/router:7447}
    HANDOVER_CONNECT_TIMEOUT: "300"
  depends_on:
    router:
      condition: service_healthy

x-listening: &listening
  interval: 3s
  timeout: 5s
  retries: 30
  start_period: 120s

services:
  world:
    # 15 frames a second: H.264 encoding and decoding and the registration on top of the
    # whole pipeline leave the world's clock too far behind on a small machine.
    command: ["world", "--camera-rate", "15"]

  sdh-emulator:
    <<: *emulator
    command: ["emulate", "sdh", "--on", "tcp:0.0.0.0:2300"]
    healthcheck:
      <<: *listening
      test: ["CMD", "handover", "health", "listener", "--port", "2300"]

  dsacon-emulator:
    <<: *emulator
    # The controller's own start-up: it answers nothing for its first 8 s (HARDWARE.md §2).
    command: ["emulate", "dsacon", "--on", "tcp:0.0.0.0:13000", "--boot-s", "8"]
    healthcheck:  # listening, not yet answering: the gripper waits out the start-up itself
      <<: *listening
      test: ["CMD", "handover", "health", "listener", "--port", "13000"]

  gen3-vision-emulator:
    <<: *emulator
    command: ["emulate", "gen3-vision", "--on", "tcp:0.0.0.0:8554",
              "--calibration", "/calibration/gen3.json"]
    volumes:
      - calibration:/calibration
    healthcheck:
      <<: *listening
      test: ["CMD", "handover", "health", "listener", "--port", "8554",
             "--file", "/calibration/gen3.json"]

  ros2-arm-emulator:
    <<: *emulator
    command: ["emulate", "ros2-arm", "--rate", "100"]

  robot_bridge:
    # The emulated module's calibration stands in for the Kortex API's (KORTEX_CALIBRATION).
    volumes:
      - calibration:/calibration:ro
    depends_on:
      gen3-vision-emulator: {condition: service_healthy}

  gripper:
    depends_on:
      sdh-emulator: {condition: service_healthy}
      dsacon-emulator: {condition: service_healthy}

volumes:
  calibration: {}
