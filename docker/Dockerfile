# spectravol: the HTTP service on Debian bookworm, with the Vulkan loader and Mesa's lavapipe (software Vulkan) from
# bookworm-backports (Mesa 25; bookworm's own 22.3 leaks memory on every frame), so it renders on hosts without a GPU
# and on NVIDIA hosts (`docker run --gpus all`, see README.md).
#
#   docker build -f docker/Dockerfile -t spectravol .     # from the repository root; pulls rust and debian images
#   scripts/docker-build                                  # local parts only (debootstrap base, a prebuilt binary)
#
# Build arguments:
#   BASE_IMAGE  the runtime's base, Debian bookworm (default debian:bookworm-slim)
#   RUST_IMAGE  the build stage's image, Rust >= 1.90 on bookworm (default rust:1.90-slim-bookworm; Cargo.lock's
#               ordered-float 5.5, under wgpu-hal, needs 1.90)
#   PREBUILT    a path in the build context of an already built (release, stripped) `spectravol` for bookworm: the
#               build stage copies it instead of running cargo. scripts/docker-build uses it; the runtime stage is
#               the same either way.
ARG BASE_IMAGE=debian:bookworm-slim
ARG RUST_IMAGE=rust:1.90-slim-bookworm

FROM ${RUST_IMAGE} AS build
# Marks the classic builder's leftover image of this stage (scripts/docker-build removes it).
LABEL spectravol.stage=build
ARG PREBUILT=
WORKDIR /src
COPY . .
RUN set -eu; \
    if [ -n "$PREBUILT" ]; then \
      install -D -m 0755 "$PREBUILT" /out/spectravol; \
    else \
      cargo build --release --locked -p spectravol-server --bin spectravol; \
      mkdir -p /out; \
      strip -o /out/spectravol target/release/spectravol; \
    fi

FROM ${BASE_IMAGE} AS runtime
ARG DEBIAN_MIRROR=http://deb.debian.org/debian
# The Vulkan loader (libvulkan1; on NVIDIA hosts the container toolkit adds the driver and its ICD file) and
# lavapipe from Mesa 25 (mesa-vulkan-drivers from bookworm-backports). The build fails if Mesa is older than 25.
RUN set -eux; \
    echo "deb ${DEBIAN_MIRROR} bookworm-backports main" > /etc/apt/sources.list.d/bookworm-backports.list; \
    apt-get update; \
    DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends libvulkan1; \
    DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends -t bookworm-backports mesa-vulkan-drivers; \
    mesa="$(dpkg-query -W -f='${Version}' mesa-vulkan-drivers)"; \
    [ "${mesa%%.*}" -ge 25 ] || { echo "mesa-vulkan-drivers $mesa < 25" >&2; exit 1; }; \
    rm -rf /var/lib/apt/lists/* /var/cache/apt/archives/*.deb; \
    groupadd --system --gid 10001 spectravol; \
    useradd --system --uid 10001 --gid spectravol --home-dir /var/lib/spectravol --no-create-home \
      --shell /usr/sbin/nologin spectravol; \
    install -d -o spectravol -g spectravol -m 0750 /var/lib/spectravol; \
    install -d -o spectravol -g spectravol -m 0700 /run/spectravol; \
    install -d -m 0755 /data
COPY --from=build /out/spectravol /usr/local/bin/spectravol
# The service: every flag of `spectravol serve` has its SPECTRAVOL_* variable (`docker run ... serve --help`).
#   /var/lib/spectravol  the durable dataset store (uploads survive restarts; replicas may share it)
#   /data                an optional read-only directory of volume files, served as datasets `file:<path>`
# Graceful shutdown gets 7 s (the process is gone about 0.3 s later), inside `docker stop`'s 10 s before SIGKILL.
ENV SPECTRAVOL_ADDR=0.0.0.0:8080 \
    SPECTRAVOL_STORE_DIR=/var/lib/spectravol \
    SPECTRAVOL_DATA_DIR=/data \
    SPECTRAVOL_SHUTDOWN_TIMEOUT_S=7 \
    XDG_RUNTIME_DIR=/run/spectravol \
    NVIDIA_DRIVER_CAPABILITIES=graphics,compute,utility
USER spectravol:spectravol
WORKDIR /var/lib/spectravol
VOLUME ["/var/lib/spectravol"]
EXPOSE 8080
STOPSIGNAL SIGTERM
HEALTHCHECK --interval=10s --timeout=5s --start-period=60s --retries=3 \
    CMD ["spectravol", "health", "--url", "http://127.0.0.1:8080/health/ready", "--timeout-s", "3"]
ENTRYPOINT ["spectravol"]
CMD ["serve"]
