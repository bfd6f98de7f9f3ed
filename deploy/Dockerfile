# syntax=docker/dockerfile:1
#
# blindspot-server image: Debian 12, built from this source tree.
#
#   docker build -f deploy/Dockerfile -t blindspot:dev .
#   docker run --rm -p 50051:50051 -p 9464:9464 \
#       -v blindspot-data:/var/lib/blindspot blindspot:dev
#
# (run from the repository root: the build context is the whole tree;
# deploy/Dockerfile.dockerignore keeps build directories and .git out of it).
#
# NOT BUILT HERE: there is no container engine on the machines this was
# written on. It is kept right by construction instead:
#   - the build stage runs the project's own scripts/install-deps.sh and the
#     same cmake commands as a developer (README.md), on the same Debian 12;
#   - the runtime packages are the Debian 12 packages that own the shared
#     libraries `ldd build/bin/blindspot-server` lists (found with dpkg -S),
#     named with apt-cache; their own dependencies (libgrpc29, libre2-9,
#     libc-ares2, libssl3, ...) come with them;
#   - the runtime stage fails to build if any shared library of the two
#     binaries is not found (the `ldd` check below), so a missing package
#     is a build error, not a crash at start.

# ------------------------------------------------------------------ build
FROM debian:12 AS build

# Dependencies first, as their own layer: they change less than the source.
COPY scripts/install-deps.sh /src/scripts/install-deps.sh
RUN /src/scripts/install-deps.sh && rm -rf /var/lib/apt/lists/*

COPY . /src
WORKDIR /src
RUN cmake -S . -B build -DCMAKE_BUILD_TYPE=Release \
          -DBLINDSPOT_BUILD_TESTS=OFF -DBLINDSPOT_BUILD_BENCHMARKS=OFF \
 && cmake --build build -j"$(nproc)" --target blindspot-server blindspot-cli \
 && strip build/bin/blindspot-server build/bin/blindspot-cli

# ---------------------------------------------------------------- runtime
FROM debian:12-slim AS runtime

# Shared libraries only (no -dev packages, no compilers):
#   libgrpc++1.51      gRPC C++ (pulls libgrpc29, libre2-9, libc-ares2, libssl3)
#   libprotobuf32      Protocol Buffers 3.21
#   libabsl20220623    Abseil
#   liboctomap1.9      OctoMap (liboctomath)
#   libcpp-httplib0.11 the Prometheus endpoint (--metrics_listen)
#   libtcmalloc-minimal4 gperftools' TCMalloc, the server's allocator
RUN apt-get update \
 && apt-get install -y --no-install-recommends \
      libgrpc++1.51 libprotobuf32 libabsl20220623 liboctomap1.9 \
      libcpp-httplib0.11 libtcmalloc-minimal4 \
 && rm -rf /var/lib/apt/lists/*

COPY --from=build /src/build/bin/blindspot-server /usr/local/bin/blindspot-server
COPY --from=build /src/build/bin/blindspot-cli /usr/local/bin/blindspot-cli

# Every shared library resolves (fails the build otherwise).
RUN for b in /usr/local/bin/blindspot-server /usr/local/bin/blindspot-cli; do \
      if ldd "$b" | grep "not found"; then \
        echo "missing runtime library for $b" >&2; exit 1; \
      fi; \
    done

# A fixed, unprivileged user; numeric so that Kubernetes' runAsNonRoot can
# verify it. The data dir is its home and the volume.
RUN groupadd --system --gid 10001 blindspot \
 && useradd --system --uid 10001 --gid 10001 --no-create-home \
      --home-dir /var/lib/blindspot --shell /usr/sbin/nologin blindspot \
 && install -d -o 10001 -g 10001 -m 0750 /var/lib/blindspot
USER 10001:10001
WORKDIR /var/lib/blindspot
VOLUME /var/lib/blindspot

# 50051: gRPC (blindspot.v1.PlannerService, grpc.health.v1, reflection).
# 9464: Prometheus text, GET /metrics (--metrics_listen, below).
EXPOSE 50051 9464

# grpc.health.v1 of the whole server: exit 0 only when SERVING (a draining
# server is NOT_SERVING and reported unhealthy). Without the proxy
# variables: gRPC would send even this loopback call through a proxy given
# to the container.
HEALTHCHECK --interval=10s --timeout=3s --start-period=15s --retries=3 \
  CMD ["/usr/bin/env", "-u", "grpc_proxy", "-u", "https_proxy", \
       "-u", "http_proxy", "/usr/local/bin/blindspot-cli", \
       "--target=127.0.0.1:50051", "--deadline_s=2", "health"]

# SIGTERM (docker stop, Kubernetes) drains for up to 10 s and saves every
# vehicle: give the container at least 15 s to stop (docker stop -t 15;
# terminationGracePeriodSeconds in deploy/k8s). exec form: the server is
# PID 1 and receives the signal itself.
STOPSIGNAL SIGTERM
ENTRYPOINT ["/usr/local/bin/blindspot-server", "--listen=0.0.0.0:50051", \
            "--data_dir=/var/lib/blindspot"]
# Default extra flags; `docker run IMAGE --flag=...` replaces them.
CMD ["--metrics_listen=0.0.0.0:9464"]
