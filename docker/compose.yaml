# spectravol with Docker Compose (`docker compose` or docker-compose >= 1.28), from the repository root:
#
#   scripts/docker-build                                            # spectravol:local and spectravol-nginx:local
#   docker compose -f docker/compose.yaml up -d                     # one server on port 8080
#   docker compose -f docker/compose.yaml --profile cluster up -d router
#                                                                   # three replicas behind nginx on port 8080
#
# (Name the router: a plain `--profile cluster up` would also start the single server, which wants port 8080 too.)
# Environment: SPECTRAVOL_IMAGE, SPECTRAVOL_NGINX_IMAGE (the images), SPECTRAVOL_PORT (host port, default 8080),
# SPECTRAVOL_HOST_DATA (a host directory of volume files, mounted read-only at /data; an empty volume otherwise).
# On an NVIDIA host add the GPU to a service (Compose's device reservations), as in README.md.

x-spectravol: &spectravol
  image: ${SPECTRAVOL_IMAGE:-spectravol:local}
  build:
    context: ..
    dockerfile: docker/Dockerfile
  restart: unless-stopped
  # SIGTERM, then SIGKILL after this; the server's own shutdown deadline is 7 s (SPECTRAVOL_SHUTDOWN_TIMEOUT_S).
  stop_grace_period: 10s
  healthcheck:
    test: ["CMD", "spectravol", "health", "--url", "http://127.0.0.1:8080/health/ready"]
    interval: 10s
    timeout: 5s
    start_period: 60s
    retries: 3

services:
  # The single server: the dataset store in the `store` volume, optional read-only data at /data.
  spectravol:
    <<: *spectravol
    ports:
      - "${SPECTRAVOL_PORT:-8080}:8080"
    volumes:
      - store:/var/lib/spectravol
      - ${SPECTRAVOL_HOST_DATA:-data}:/data:ro

  # The cluster: three replicas sharing one store, each named in X-Served-By by its host name.
  replica-1:
    <<: *spectravol
    profiles: ["cluster"]
    hostname: replica-1
    volumes:
      - cluster-store:/var/lib/spectravol
      - ${SPECTRAVOL_HOST_DATA:-data}:/data:ro
  replica-2:
    <<: *spectravol
    profiles: ["cluster"]
    hostname: replica-2
    volumes:
      - cluster-store:/var/lib/spectravol
      - ${SPECTRAVOL_HOST_DATA:-data}:/data:ro
  replica-3:
    <<: *spectravol
    profiles: ["cluster"]
    hostname: replica-3
    volumes:
      - cluster-store:/var/lib/spectravol
      - ${SPECTRAVOL_HOST_DATA:-data}:/data:ro

  # nginx: `hash $dataset_id consistent` over the replicas (docker/nginx/nginx.conf).
  router:
    image: ${SPECTRAVOL_NGINX_IMAGE:-spectravol-nginx:local}
    build:
      context: nginx
    profiles: ["cluster"]
    restart: unless-stopped
    depends_on:
      - replica-1
      - replica-2
      - replica-3
    ports:
      - "${SPECTRAVOL_PORT:-8080}:8080"

volumes:
  store:
  cluster-store:
  data:
