# TLS on every link (mutual TLS + the same user/password and access control), as an override:
#
#   deploy/tls/make-certs.sh deploy/tls/out          # once: CA, router and per-role certificates
#   docker compose -f deploy/docker-compose.yml -f deploy/docker-compose.tls.yml up --build
#   hiermap compose-run deploy/docker-compose.yml deploy/docker-compose.tls.yml   # same, no Docker
#
# HIERMAP_CERTS=DIR points at another certificate directory. See docs/deploy.md, "TLS".

x-certs: &certs
  - ${HIERMAP_CERTS:-./tls/out}:/etc/hiermap/certs:ro

services:
  router:
    command: ["-c", "/etc/zenoh/tls/router.json5"]
    volumes: *certs

  uav1:
    environment:
      ZENOH_CONFIG: /etc/zenoh/tls/uav1.json5
      HIERMAP_CONNECT: tls/router:7447
    volumes: *certs

  ugv1-segmentation:
    environment:
      ZENOH_CONFIG: /etc/zenoh/tls/ugv1.json5
      HIERMAP_CONNECT: tls/router:7447
    volumes: *certs

  ugv1-eigenspace:
    environment:
      ZENOH_CONFIG: /etc/zenoh/tls/ugv1.json5
      HIERMAP_CONNECT: tls/router:7447
    volumes: *certs

  ugv1-bayes:
    environment:
      ZENOH_CONFIG: /etc/zenoh/tls/ugv1.json5
      HIERMAP_CONNECT: tls/router:7447
    volumes: *certs

  ugv1-verify:
    environment:
      ZENOH_CONFIG: /etc/zenoh/tls/ugv1.json5
      HIERMAP_CONNECT: tls/router:7447
    volumes: *certs

  ugv1-lcai:
    environment:
      ZENOH_CONFIG: /etc/zenoh/tls/ugv1.json5
      HIERMAP_CONNECT: tls/router:7447
    volumes: *certs

  ugv1-recorder:
    environment:
      ZENOH_CONFIG: /etc/zenoh/tls/ugv1.json5
      HIERMAP_CONNECT: tls/router:7447
    volumes: *certs

  ugv1-ingest:
    environment:
      ZENOH_CONFIG: /etc/zenoh/tls/ugv1.json5
      HIERMAP_CONNECT: tls/router:7447
    volumes: *certs

  ugv2-segmentation:
    environment:
      ZENOH_CONFIG: /etc/zenoh/tls/ugv2.json5
      HIERMAP_CONNECT: tls/router:7447
    volumes: *certs

  ugv2-eigenspace:
    environment:
      ZENOH_CONFIG: /etc/zenoh/tls/ugv2.json5
      HIERMAP_CONNECT: tls/router:7447
    volumes: *certs

  ugv2-bayes:
    environment:
      ZENOH_CONFIG: /etc/zenoh/tls/ugv2.json5
      HIERMAP_CONNECT: tls/router:7447
    volumes: *certs

  ugv2-verify:
    environment:
      ZENOH_CONFIG: /etc/zenoh/tls/ugv2.json5
      HIERMAP_CONNECT: tls/router:7447
    volumes: *certs

  ugv2-lcai:
    environment:
      ZENOH_CONFIG: /etc/zenoh/tls/ugv2.json5
      HIERMAP_CONNECT: tls/router:7447
    volumes: *certs

  ugv2-crossloc:
    environment:
      ZENOH_CONFIG: /etc/zenoh/tls/ugv2.json5
      HIERMAP_CONNECT: tls/router:7447
    volumes: *certs

  ugv2-recorder:
    environment:
      ZENOH_CONFIG: /etc/zenoh/tls/ugv2.json5
      HIERMAP_CONNECT: tls/router:7447
    volumes: *certs

  ugv2-ingest:
    environment:
      ZENOH_CONFIG: /etc/zenoh/tls/ugv2.json5
      HIERMAP_CONNECT: tls/router:7447
    volumes: *certs

  operator:
    command: ["status", "--connect", "tls/router:7447"]
    environment:
      ZENOH_CONFIG: /etc/zenoh/tls/operator.json5
    volumes: *certs

  operator-check:
    environment:
      ZENOH_CONFIG: /etc/zenoh/tls/operator.json5
    volumes: *certs
