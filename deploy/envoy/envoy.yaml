# Envoy (v3 API) in front of three blindspot-server replicas: the same
# policy as deploy/haproxy/haproxy.cfg, for sites that run Envoy.
#
# NOT TESTED: there is no Envoy package on the build machines
# (docs/BUILD-NOTES.md). Written against the Envoy v3 API reference
# (HttpConnectionManager, RouteAction.hash_policy, Cluster RING_HASH,
# HealthCheck.grpc_health_check); validate it on your Envoy with
#   envoy --mode validate -c deploy/envoy/envoy.yaml
# before use.
#
# Envoy does not expand environment variables in its config: the replica
# addresses below are the Kubernetes names of deploy/k8s (StatefulSet
# "blindspot", headless Service "blindspot-headless", namespace
# "blindspot"); edit them for another site.
#
# - Clients speak cleartext HTTP/2 (h2c, prior knowledge): codec_type HTTP2
#   downstream, HTTP/2 upstream (explicit_http_config).
# - Every call is routed on its own, hashed on the routing header
#   x-blindspot-vehicle (planner.proto, "Routing") onto a ring of the
#   replicas (RING_HASH): a vehicle's calls reach the replica holding its
#   map; when a replica leaves, only its vehicles move. Calls without the
#   header (ListVehicles, health) go to any replica.
# - The ring is built from the replicas' host names, not their addresses
#   (use_hostname_for_hashing): a pod that comes back with a new IP keeps
#   its place, and every Envoy instance builds the same ring.
# - Health: grpc.health.v1.Health/Check with service "" (Envoy speaks it
#   natively); NOT_SERVING (a replica draining after SIGTERM) is unhealthy.
# - No route timeout (0s): streaming calls (ExportMap, ImportMap) may last;
#   the client's grpc-timeout is honoured, capped at 5 minutes.
#
# Limits until durability lands (issue 7): a vehicle lives in the memory of
# one replica; when it dies its vehicles are NOT_FOUND elsewhere.

admin:
  address:
    socket_address: {address: 127.0.0.1, port_value: 9901}

static_resources:
  listeners:
    - name: grpc
      address:
        socket_address: {address: 0.0.0.0, port_value: 50051}
      filter_chains:
        - filters:
            - name: envoy.filters.network.http_connection_manager
              typed_config:
                "@type": type.googleapis.com/envoy.extensions.filters.network.http_connection_manager.v3.HttpConnectionManager
                stat_prefix: blindspot_grpc
                codec_type: HTTP2
                # Idle client channels (a vehicle between flights) stay up.
                common_http_protocol_options:
                  idle_timeout: 3600s
                # A call may wait this long for its next frame.
                stream_idle_timeout: 300s
                http2_protocol_options:
                  # Point clouds of several MiB per call.
                  initial_stream_window_size: 1048576
                  initial_connection_window_size: 4194304
                access_log:
                  - name: envoy.access_loggers.stdout
                    typed_config:
                      "@type": type.googleapis.com/envoy.extensions.access_loggers.stream.v3.StdoutAccessLog
                      log_format:
                        text_format_source:
                          inline_string: "[%START_TIME%] %REQ(:PATH)% vehicle=%REQ(X-BLINDSPOT-VEHICLE)% grpc-status=%GRPC_STATUS% upstream=%UPSTREAM_HOST% %DURATION%ms\n"
                route_config:
                  name: blindspot
                  virtual_hosts:
                    - name: blindspot
                      domains: ["*"]
                      routes:
                        - match:
                            prefix: "/"
                            grpc: {}
                          route:
                            cluster: blindspot
                            timeout: 0s
                            max_stream_duration:
                              grpc_timeout_header_max: 300s
                            hash_policy:
                              - header:
                                  header_name: x-blindspot-vehicle
                http_filters:
                  - name: envoy.filters.http.router
                    typed_config:
                      "@type": type.googleapis.com/envoy.extensions.filters.http.router.v3.Router

  clusters:
    - name: blindspot
      type: STRICT_DNS
      dns_lookup_family: V4_ONLY
      connect_timeout: 2s
      lb_policy: RING_HASH
      ring_hash_lb_config:
        hash_function: XX_HASH
        minimum_ring_size: 1024
        maximum_ring_size: 8192
      common_lb_config:
        consistent_hashing_lb_config:
          use_hostname_for_hashing: true
        # Keep hashing on the healthy replicas only, even when most are
        # down (no panic mode spreading vehicles onto unhealthy ones).
        healthy_panic_threshold:
          value: 0.0
      typed_extension_protocol_options:
        envoy.extensions.upstreams.http.v3.HttpProtocolOptions:
          "@type": type.googleapis.com/envoy.extensions.upstreams.http.v3.HttpProtocolOptions
          explicit_http_config:
            http2_protocol_options:
              initial_stream_window_size: 1048576
              initial_connection_window_size: 4194304
      health_checks:
        - timeout: 2s
          interval: 1s
          unhealthy_threshold: 2
          healthy_threshold: 2
          no_traffic_interval: 5s
          always_log_health_check_failures: true
          grpc_health_check:
            service_name: ""
      load_assignment:
        cluster_name: blindspot
        endpoints:
          - lb_endpoints:
              - endpoint:
                  hostname: blindspot-0
                  address:
                    socket_address:
                      address: blindspot-0.blindspot-headless.blindspot.svc.cluster.local
                      port_value: 50051
              - endpoint:
                  hostname: blindspot-1
                  address:
                    socket_address:
                      address: blindspot-1.blindspot-headless.blindspot.svc.cluster.local
                      port_value: 50051
              - endpoint:
                  hostname: blindspot-2
                  address:
                    socket_address:
                      address: blindspot-2.blindspot-headless.blindspot.svc.cluster.local
                      port_value: 50051
