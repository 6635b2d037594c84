# hiermap fleet: one Zenoh router, one UAV, two UGVs, each stage its own container.
#
#   docker compose -f deploy/docker-compose.yml up --build --exit-code-from operator-check
#   docker compose -f deploy/docker-compose.yml run --rm operator status      # who is alive
#   hiermap compose-run deploy/docker-compose.yml --timeout 300               # same, no Docker
#
# Both UGVs replay recordings/fleet.mcap (two routes in one simulated world: UGV 2 drives part of
# UGV 1's roads after UGV 1 mapped them); operator-check is the scenario's check (it exits 0 once
# UGV 2 relocalized in UGV 1's map and both maps are registered to the UAV image; docs/fleet.md).
#
# Every container gets its Zenoh client config from ZENOH_CONFIG (deploy/zenoh/<role>.json5:
# explicit router endpoint, no multicast, user/password of its role); the router enforces the
# access control of deploy/zenoh/router.json5. See docs/deploy.md.
name: hiermap

x-hiermap:
  # read by `hiermap compose-run` only (docker compose ignores x- keys): the participant whose
  # credentials observe the scenario (beliefs for the last replayed frame of every vehicle);
  # the run is complete only once every check service has also exited 0
  observer: operator
  checks: [operator-check]

x-service: &service
  image: hiermap:0.1.0
  build:
    context: ..
    dockerfile: deploy/Dockerfile
  restart: on-failure
  depends_on:
    router:
      condition: service_started
  healthcheck: &health
    interval: 5s
    timeout: 10s
    retries: 5
    start_period: 5s

# ZENOH_CONFIG holds the credentials; HIERMAP_CONNECT repeats its endpoint for the services'
# own --connect setting (which otherwise defaults to loopback)
x-ugv1: &ugv1
  ZENOH_CONFIG: /etc/zenoh/ugv1.json5
  HIERMAP_CONNECT: tcp/router:7447
x-ugv2: &ugv2
  ZENOH_CONFIG: /etc/zenoh/ugv2.json5
  HIERMAP_CONNECT: tcp/router:7447
# lcai also optimizes when the frame stream pauses (the end of a replay, a vehicle without own loop
# closures): every vehicle's map ends up registered to the UAV image
x-lcai-idle: &lcai_idle "2"

x-mounts: &mounts
  - ./zenoh:/etc/zenoh:ro
  - ../recordings:/recordings:ro
  - journals:/var/lib/hiermap

services:
  router:
    image: eclipse/zenoh:1.10.2
    command: ["-c", "/etc/zenoh/router.json5"]
    volumes:
      - ./zenoh:/etc/zenoh:ro
    ports:
      - "7447:7447"
    restart: unless-stopped

  # ---------------------------------------------------------------- UAV: georeferenced top view
  uav1:
    <<: *service
    # the georeferenced top view of the recording's world, cached for late joiners
    command: ["service", "uav", "--vehicle", "uav1", "--recording", "${UAV_RECORDING:-/recordings/fleet.mcap}"]
    environment:
      ZENOH_CONFIG: /etc/zenoh/uav1.json5
      HIERMAP_CONNECT: tcp/router:7447
    volumes: *mounts
    healthcheck:
      <<: *health
      test: ["CMD", "hiermap", "healthcheck", "--vehicle", "uav1", "--service", "uav"]

  # ---------------------------------------------------------------- UGV 1
  ugv1-segmentation:
    <<: *service
    command: ["service", "segmentation", "--vehicle", "ugv1"]
    environment: *ugv1
    volumes: *mounts
    healthcheck:
      <<: *health
      test: ["CMD", "hiermap", "healthcheck", "--vehicle", "ugv1", "--service", "segmentation"]
  ugv1-eigenspace:
    <<: *service
    command: ["service", "eigenspace", "--vehicle", "ugv1"]
    environment: *ugv1
    volumes: *mounts
    healthcheck:
      <<: *health
      test: ["CMD", "hiermap", "healthcheck", "--vehicle", "ugv1", "--service", "eigenspace"]
  ugv1-bayes:
    <<: *service
    command: ["service", "bayes", "--vehicle", "ugv1"]
    environment: *ugv1
    volumes: *mounts
    healthcheck:
      <<: *health
      test: ["CMD", "hiermap", "healthcheck", "--vehicle", "ugv1", "--service", "bayes"]
  ugv1-verify:
    <<: *service
    # geometric verification of the filter's claim (ICP against the named node's scans); off the
    # frame -> belief path: it trails on a fast replay and catches up
    command: ["service", "verify", "--vehicle", "ugv1"]
    environment: *ugv1
    volumes: *mounts
    healthcheck:
      <<: *health
      test: ["CMD", "hiermap", "healthcheck", "--vehicle", "ugv1", "--service", "verify"]
  ugv1-lcai:
    <<: *service
    command: ["service", "lcai", "--vehicle", "ugv1"]
    environment:
      <<: *ugv1
      HIERMAP_LCAI_IDLE_S: *lcai_idle
    volumes: *mounts
    healthcheck:
      <<: *health
      test: ["CMD", "hiermap", "healthcheck", "--vehicle", "ugv1", "--service", "lcai"]
  ugv1-recorder:
    <<: *service
    command: ["service", "recorder", "--vehicle", "ugv1", "--output", "/var/lib/hiermap/ugv1.mcap"]
    stop_grace_period: 30s  # the journal is written when the recorder stops
    environment: *ugv1
    volumes: *mounts
    healthcheck:
      <<: *health
      test: ["CMD", "hiermap", "healthcheck", "--vehicle", "ugv1", "--service", "recorder"]
  ugv1-ingest:
    <<: *service
    # the replay starts once every stage of the vehicle is alive (healthy here, and --wait-for
    # checks their liveliness itself), so nothing published is lost; flow-controlled by beliefs
    command:
      - service
      - ingest
      - --vehicle
      - ugv1
      - --replay
      - ${UGV1_RECORDING:-/recordings/fleet.mcap}
      - --wait-for
      - segmentation,eigenspace,bayes,verify,lcai,recorder
    environment: *ugv1
    volumes: *mounts
    healthcheck:
      # healthy once the replay is done: UGV 1 maps first, then UGV 2 drives (ugv2-ingest waits);
      # the long start period keeps a replay in progress from counting as unhealthy
      <<: *health
      test: ["CMD", "hiermap", "healthcheck", "--vehicle", "ugv1", "--service", "ingest", "--done"]
      start_period: 3600s
    depends_on:
      router: {condition: service_started}
      ugv1-segmentation: {condition: service_healthy}
      ugv1-eigenspace: {condition: service_healthy}
      ugv1-bayes: {condition: service_healthy}
      ugv1-verify: {condition: service_healthy}
      ugv1-lcai: {condition: service_healthy}
      ugv1-recorder: {condition: service_healthy}
      uav1: {condition: service_healthy}

  # ---------------------------------------------------------------- UGV 2
  ugv2-segmentation:
    <<: *service
    command: ["service", "segmentation", "--vehicle", "ugv2"]
    environment: *ugv2
    volumes: *mounts
    healthcheck:
      <<: *health
      test: ["CMD", "hiermap", "healthcheck", "--vehicle", "ugv2", "--service", "segmentation"]
  ugv2-eigenspace:
    <<: *service
    command: ["service", "eigenspace", "--vehicle", "ugv2"]
    environment: *ugv2
    volumes: *mounts
    healthcheck:
      <<: *health
      test: ["CMD", "hiermap", "healthcheck", "--vehicle", "ugv2", "--service", "eigenspace"]
  ugv2-bayes:
    <<: *service
    command: ["service", "bayes", "--vehicle", "ugv2"]
    environment: *ugv2
    volumes: *mounts
    healthcheck:
      <<: *health
      test: ["CMD", "hiermap", "healthcheck", "--vehicle", "ugv2", "--service", "bayes"]
  ugv2-verify:
    <<: *service
    # geometric verification of the filter's claim (ICP against the named node's scans); off the
    # frame -> belief path: it trails on a fast replay and catches up
    command: ["service", "verify", "--vehicle", "ugv2"]
    environment: *ugv2
    volumes: *mounts
    healthcheck:
      <<: *health
      test: ["CMD", "hiermap", "healthcheck", "--vehicle", "ugv2", "--service", "verify"]
  ugv2-lcai:
    <<: *service
    command: ["service", "lcai", "--vehicle", "ugv2"]
    environment:
      <<: *ugv2
      HIERMAP_LCAI_IDLE_S: *lcai_idle
    volumes: *mounts
    healthcheck:
      <<: *health
      test: ["CMD", "hiermap", "healthcheck", "--vehicle", "ugv2", "--service", "lcai"]
  ugv2-crossloc:  # fleet: relocalize UGV 2 in UGV 1's published map (cross loop events on ugv2/loop)
    <<: *service
    command: ["service", "crossloc", "--vehicle", "ugv2", "--peer", "ugv1"]
    environment: *ugv2
    volumes: *mounts
    healthcheck:
      <<: *health
      test: ["CMD", "hiermap", "healthcheck", "--vehicle", "ugv2", "--service", "crossloc"]
  ugv2-recorder:
    <<: *service
    command: ["service", "recorder", "--vehicle", "ugv2", "--output", "/var/lib/hiermap/ugv2.mcap"]
    stop_grace_period: 30s  # the journal is written when the recorder stops
    environment: *ugv2
    volumes: *mounts
    healthcheck:
      <<: *health
      test: ["CMD", "hiermap", "healthcheck", "--vehicle", "ugv2", "--service", "recorder"]
  ugv2-ingest:
    <<: *service
    command:
      - service
      - ingest
      - --vehicle
      - ugv2
      - --replay
      - ${UGV2_RECORDING:-/recordings/fleet.mcap}
      - --wait-for
      - segmentation,eigenspace,bayes,verify,lcai,crossloc,recorder
    environment: *ugv2
    volumes: *mounts
    healthcheck:
      <<: *health
      test: ["CMD", "hiermap", "healthcheck", "--vehicle", "ugv2", "--service", "ingest"]
    depends_on:
      router: {condition: service_started}
      ugv2-segmentation: {condition: service_healthy}
      ugv2-eigenspace: {condition: service_healthy}
      ugv2-bayes: {condition: service_healthy}
      ugv2-verify: {condition: service_healthy}
      ugv2-lcai: {condition: service_healthy}
      ugv2-recorder: {condition: service_healthy}
      ugv2-crossloc: {condition: service_healthy}
      uav1: {condition: service_healthy}
      ugv1-ingest: {condition: service_healthy}  # UGV 1's replay is done: its map is published

  # ---------------------------------------------------------------- the scenario's check
  operator-check:
    <<: *service
    # as the operator: both vehicles answer `query node`, UGV 2 confirmed a cross loop naming a
    # submap of UGV 1's map, both maps are registered to the UAV image up to their last frame;
    # exit 0 then (the merged map is in the journals volume), exit 2 naming what is unmet
    restart: "no"
    command:
      - fleet-map
      - --vehicles
      - ugv1,ugv2
      - --cross
      - ugv2:ugv1
      - --common-frame
      - --done
      - --wait
      - ${FLEET_CHECK_WAIT_S:-600}
      - --json
      - /var/lib/hiermap/fleet-map.json
    healthcheck:
      disable: true
    environment:
      ZENOH_CONFIG: /etc/zenoh/operator.json5
    volumes: *mounts
    depends_on:
      router: {condition: service_started}
      ugv1-ingest: {condition: service_started}
      ugv2-ingest: {condition: service_started}

  # ---------------------------------------------------------------- operator side (on demand)
  operator:
    <<: *service
    profiles: ["tools"]
    restart: "no"
    command: ["status", "--connect", "tcp/router:7447"]
    healthcheck:
      disable: true
    environment:
      ZENOH_CONFIG: /etc/zenoh/operator.json5
    volumes:
      - ./zenoh:/etc/zenoh:ro

volumes:
  journals:
