# A Ray head, scalable Ray workers and a coordinator whose database and artifacts live on a volume.
#
#   docker compose -f docker/compose.yaml up --build --scale ray-worker=3
#   docker compose -f docker/compose.yaml run --rm coordinator status        # any minsub-orch command
#
# Ray's ports stay on the internal network `ray`, which has no route out and publishes nothing
# to the host. Ray 2.61 also requires a token on every cluster: the head makes it in the volume
# `ray-auth` (its ~/.ray), which the workers and the coordinator mount too. See docs/CLUSTER.md
# before exposing anything.
#
# The project name (minsub-orch) is in docker/.env, not in a top-level `name:`, so that both
# Compose v2 and Debian's docker-compose (v1) read this file; CI checks it with
# `docker-compose -f docker/compose.yaml config` (tests/test_docker.py).

x-image: &image
  build:
    context: ..
    dockerfile: docker/Dockerfile
  image: minsub-orch:latest
  shm_size: "2gb"          # Ray's object store lives in /dev/shm
  networks: [ray]
  environment:
    RAY_HEAD: ray-head:6379
    RAY_CPUS: "2"
  volumes:
    - ray-auth:/root/.ray  # the cluster's token (~/.ray/auth_token), made by the head

services:
  ray-head:
    <<: *image
    command: ["head"]
    healthcheck:
      test: ["CMD", "ray", "status", "--address", "127.0.0.1:6379"]
      interval: 5s
      retries: 24

  ray-worker:
    <<: *image
    command: ["worker"]
    depends_on:
      ray-head: {condition: service_healthy}
    deploy:
      replicas: 2

  coordinator:
    <<: *image
    # Drives the run; its tasks run on the head and the workers. Resume after a restart with
    #   docker compose run --rm coordinator resume 1
    # (the entrypoint runs every command on the cluster at RAY_HEAD, not in this container).
    command: ["coordinator", "--preset", "quick", "--workers", "4"]
    environment:
      RAY_HEAD: ray-head:6379
      MINSUB_DB: /data/minsub.db
      MINSUB_STORAGE: /data/minsub-runs
    volumes:
      - ray-auth:/root/.ray
      - minsub-data:/data
    depends_on:
      ray-head: {condition: service_healthy}

networks:
  ray:
    internal: true

volumes:
  ray-auth:
  minsub-data:
