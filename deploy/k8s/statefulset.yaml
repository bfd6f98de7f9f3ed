# Three blindspot-server replicas. Each pod has a stable name (blindspot-0,
# -1, -2) and DNS name (blindspot-N.blindspot-headless.blindspot.svc...),
# which the balancer (haproxy.yaml) names one server line each: a replica
# keeps its place on the hash ring across restarts.
#
# Data: one ReadWriteMany volume shared by all replicas (the PVC below),
# one data dir for all: every acknowledged UpdateMap is in the vehicle's
# log there before the reply, a replica holds a vehicle under a per-vehicle
# lease (<data_dir>/vehicles/<id>/LEASE, flock), and a replica that gets a
# vehicle it does not hold loads it from the shared dir (snapshot + log).
# When a pod dies its leases go with it, so its vehicles continue on the
# replicas the balancer now hashes them to. The volume's filesystem must
# honour flock across nodes (NFSv4 with locking, CephFS): see
# docs/DEPLOY.md.
#
# Sizing: about 50 MB per vehicle (map window, octree, session; see
# docs/BENCHMARKS.md), so 4 GiB holds --max_vehicles=64 with room for the
# process itself; 2 CPUs for --workers=2. Requests equal limits (QoS
# Guaranteed): a planning server should not be throttled or evicted first.
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: blindspot
  namespace: blindspot
  labels:
    app.kubernetes.io/name: blindspot
    app.kubernetes.io/component: planner
spec:
  serviceName: blindspot-headless
  replicas: 3
  # Replicas do not depend on each other: start and replace them in
  # parallel.
  podManagementPolicy: Parallel
  updateStrategy:
    type: RollingUpdate
  selector:
    matchLabels:
      app.kubernetes.io/name: blindspot
      app.kubernetes.io/component: planner
  template:
    metadata:
      labels:
        app.kubernetes.io/name: blindspot
        app.kubernetes.io/component: planner
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "9464"
        prometheus.io/path: /metrics
    spec:
      # SIGTERM: NOT_SERVING, drain up to 10 s, save every vehicle.
      terminationGracePeriodSeconds: 45
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        # Makes the shared volume writable for the server where the volume
        # driver supports it; for NFS-like volumes without fsGroup support,
        # give uid/gid 10001 write access to the export's root instead.
        fsGroup: 10001
        fsGroupChangePolicy: OnRootMismatch
        seccompProfile:
          type: RuntimeDefault
      affinity:
        podAntiAffinity:
          # One replica per node where possible: a node failure takes one.
          preferredDuringSchedulingIgnoredDuringExecution:
            - weight: 100
              podAffinityTerm:
                topologyKey: kubernetes.io/hostname
                labelSelector:
                  matchLabels:
                    app.kubernetes.io/name: blindspot
                    app.kubernetes.io/component: planner
      containers:
        - name: blindspot-server
          image: blindspot  # deploy/Dockerfile; tag set in kustomization.yaml
          imagePullPolicy: IfNotPresent
          command: ["/usr/local/bin/blindspot-server"]
          args:
            - --listen=0.0.0.0:50051
            - --data_dir=/var/lib/blindspot
            - --replica_id=$(POD_NAME)
            - --require_routing_header
            - --workers=2
            - --max_vehicles=64
            - --save_interval_s=5
            - --metrics_listen=0.0.0.0:9464
          env:
            - name: POD_NAME
              valueFrom:
                fieldRef:
                  fieldPath: metadata.name
          ports:
            - name: grpc
              containerPort: 50051
              protocol: TCP
            - name: metrics
              containerPort: 9464
              protocol: TCP
          resources:
            requests:
              cpu: "2"
              memory: 4Gi
            limits:
              cpu: "2"
              memory: 4Gi
          # Kubernetes' own gRPC probes (grpc.health.v1, service ""): GA
          # since Kubernetes 1.27, beta and on by default since 1.24.
          startupProbe:
            # Reloading many vehicles from the data dir takes a while.
            grpc:
              port: 50051
            periodSeconds: 2
            failureThreshold: 90
          readinessProbe:
            grpc:
              port: 50051
            periodSeconds: 5
            timeoutSeconds: 2
            failureThreshold: 2
          livenessProbe:
            grpc:
              port: 50051
            periodSeconds: 10
            timeoutSeconds: 3
            failureThreshold: 3
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: data
              mountPath: /var/lib/blindspot
      volumes:
        - name: data
          persistentVolumeClaim:
            claimName: blindspot-data
---
# The data volume shared by all replicas: ReadWriteMany, so every replica
# (and, once durability lands, any replica taking over a vehicle) reaches
# every vehicle's files. Needs a storage class that offers RWX (NFS, CephFS,
# EFS, Azure Files, Filestore, ...) and supports flock (the store's LOCK):
# NFSv4 does.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: blindspot-data
  namespace: blindspot
  labels:
    app.kubernetes.io/name: blindspot
spec:
  accessModes: ["ReadWriteMany"]
  # storageClassName: nfs-client   # a class of your cluster that offers RWX
  resources:
    requests:
      # 3 replicas x 64 vehicles, a few tens of MB of map and state each,
      # two generations during a save.
      storage: 50Gi
