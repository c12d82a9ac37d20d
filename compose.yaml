# The whole pipeline on the simulated lab: `docker compose up` or `docker-compose up` (1.29).
# Build the image first: bash scripts/docker-build
#
# Environment (or .env):
#   HANDOVER_IMAGE      image to run (handover:latest)
#   HANDOVER_ROBOT      robot id (gen3)
#   HANDOVER_CONNECT    the router endpoint services connect to (tcp/router:7447); point it
#                       at another host's router to run services on separate machines
#   HANDOVER_PORT       the router's port on this host (7447), for any Zenoh client
#   HANDOVER_POLICY     fusion's policy (fusion; torque, vision, force, force+vision)
#   HANDOVER_SUBJECTS   study subjects the trials service runs (5: the main job)
#   HANDOVER_RECORDINGS the host folder for recordings (./recordings)
#   COMPOSE_PROFILES    sim (in .env): the simulated world and its trials; real hardware:
#                       COMPOSE_PROFILES=hardware docker-compose -f compose.yaml -f compose.hardware.yaml up
#
# Recordings of every sample on handover/** go to ./recordings (the recorder), and the
# study's report and per-trial recordings to ./recordings/study (the trials service).

x-handover: &handover
  image: ${HANDOVER_IMAGE:-handover:latest}
  init: true
  restart: unless-stopped
  environment: &environment
    HANDOVER_ROBOT: ${HANDOVER_ROBOT:-gen3}
    HANDOVER_CONNECT: ${HANDOVER_CONNECT:-tcp/router:7447}
    HANDOVER_CONNECT_TIMEOUT: "300"
  depends_on:
    router:
      condition: service_healthy

x-health: &health
  interval: 15s
  timeout: 10s
  retries: 5
  start_period: 180s

services:
  router:
    image: ${HANDOVER_IMAGE:-handover:latest}
    init: true
    restart: unless-stopped
    command: ["router", "--listen", "tcp/0.0.0.0:7447"]
    ports:
      - "${HANDOVER_PORT:-7447}:7447"
    healthcheck:
      <<: *health
      test: ["CMD", "handover", "health", "router", "--connect", "tcp/127.0.0.1:7447"]

  world:
    <<: *handover
    profiles: ["sim"]
    command: ["world"]
    healthcheck:
      <<: *health
      test: ["CMD", "handover", "health", "world"]

  robot_bridge:
    <<: *handover
    command: ["robot_bridge", "--arm", "${HANDOVER_ARM:-sim}", "--camera", "${HANDOVER_CAMERA:-sim}"]
    environment:
      <<: *environment
      KORTEX_IP: ${KORTEX_IP:-192.168.1.10}
    healthcheck:
      <<: *health
      test: ["CMD", "handover", "health", "robot_bridge"]

  gripper:
    <<: *handover
    command: ["gripper", "--hand", "${HANDOVER_HAND:-sim}"]
    environment:
      <<: *environment
      SDH_PORT: ${SDH_PORT:-/dev/ttyUSB0}
    healthcheck:
      <<: *health
      test: ["CMD", "handover", "health", "gripper"]

  torque_classifier:
    <<: *handover
    command: ["torque_classifier"]
    healthcheck:
      <<: *health
      test: ["CMD", "handover", "health", "torque_classifier"]

  fingertip_detector:
    <<: *handover
    command: ["fingertip_detector", "--grasp", "pinch"]
    healthcheck:
      <<: *health
      test: ["CMD", "handover", "health", "fingertip_detector"]

  fusion:
    <<: *handover
    command: ["fusion", "--policy", "${HANDOVER_POLICY:-fusion}"]
    healthcheck:
      <<: *health
      test: ["CMD", "handover", "health", "fusion"]

  recorder:
    <<: *handover
    command: ["record", "--dir", "/recordings"]
    volumes:
      - ${HANDOVER_RECORDINGS:-./recordings}:/recordings
    healthcheck:
      <<: *health
      test: ["CMD", "handover", "health", "recorder"]

  # The study's subjects receive the object, one trial after another (the main job).
  trials:
    <<: *handover
    profiles: ["sim"]
    restart: "no"
    command: ["experiment", "--connect", "${HANDOVER_CONNECT:-tcp/router:7447}",
              "--subjects", "${HANDOVER_SUBJECTS:-5}", "--out", "/recordings/study"]
    volumes:
      - ${HANDOVER_RECORDINGS:-./recordings}:/recordings
    depends_on:
      world: {condition: service_healthy}
      robot_bridge: {condition: service_healthy}
      gripper: {condition: service_healthy}
      torque_classifier: {condition: service_healthy}
      fingertip_detector: {condition: service_healthy}
      fusion: {condition: service_healthy}
