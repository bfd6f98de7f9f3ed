# The balancer: two HAProxy pods running deploy/haproxy/haproxy.cfg (from
# the ConfigMap in haproxy-configmap.yaml), behind the ClusterIP Service
# "blindspot" (service.yaml).
#
# Both pods hash identically: the same server lines with the same ids, each
# naming one StatefulSet replica by its stable DNS name. Each pod checks the
# replicas itself, so for a second or two after a replica goes down or
# comes back the two may disagree about it, and the calls of that replica's
# vehicles may then reach different replicas through the two balancers.
#
# Three replicas are fixed in the cfg (BLINDSPOT_BACKEND_1..3). To run more,
# add server lines with new ids and names to the cfg and set their
# variables here: a server-template fed from DNS would fill its slots in
# whatever order DNS answers, and the hash ring would differ between
# balancer pods and across restarts.
#
# After changing the ConfigMap: kubectl -n blindspot rollout restart
# deployment/blindspot-haproxy
apiVersion: apps/v1
kind: Deployment
metadata:
  name: blindspot-haproxy
  namespace: blindspot
  labels:
    app.kubernetes.io/name: blindspot
    app.kubernetes.io/component: balancer
spec:
  replicas: 2
  selector:
    matchLabels:
      app.kubernetes.io/name: blindspot
      app.kubernetes.io/component: balancer
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxUnavailable: 0
      maxSurge: 1
  template:
    metadata:
      labels:
        app.kubernetes.io/name: blindspot
        app.kubernetes.io/component: balancer
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "8404"
        prometheus.io/path: /metrics
    spec:
      terminationGracePeriodSeconds: 30
      securityContext:
        runAsNonRoot: true
        # The official haproxy image's "haproxy" user.
        runAsUser: 99
        runAsGroup: 99
        seccompProfile:
          type: RuntimeDefault
      affinity:
        podAntiAffinity:
          preferredDuringSchedulingIgnoredDuringExecution:
            - weight: 100
              podAffinityTerm:
                topologyKey: kubernetes.io/hostname
                labelSelector:
                  matchLabels:
                    app.kubernetes.io/name: blindspot
                    app.kubernetes.io/component: balancer
      containers:
        - name: haproxy
          # The 2.6 branch, the version the cfg is tested with (Debian 12's
          # haproxy 2.6; tests/deploy/test_haproxy.py).
          image: docker.io/library/haproxy:2.6
          imagePullPolicy: IfNotPresent
          command: ["haproxy"]
          args: ["-db", "-f", "/usr/local/etc/haproxy/haproxy.cfg"]
          env:
            - name: POD_NAMESPACE
              valueFrom:
                fieldRef:
                  fieldPath: metadata.namespace
            - name: BLINDSPOT_LISTEN
              value: "0.0.0.0:50051"
            - name: BLINDSPOT_HAPROXY_STATS
              value: "0.0.0.0:8404"
            # Fully qualified: HAProxy's resolver ignores resolv.conf's
            # search list. Assumes the cluster domain cluster.local.
            - name: BLINDSPOT_BACKEND_1
              value: "blindspot-0.blindspot-headless.$(POD_NAMESPACE).svc.cluster.local:50051"
            - name: BLINDSPOT_BACKEND_2
              value: "blindspot-1.blindspot-headless.$(POD_NAMESPACE).svc.cluster.local:50051"
            - name: BLINDSPOT_BACKEND_3
              value: "blindspot-2.blindspot-headless.$(POD_NAMESPACE).svc.cluster.local:50051"
          ports:
            - name: grpc
              containerPort: 50051
              protocol: TCP
            - name: stats
              containerPort: 8404
              protocol: TCP
          # monitor-uri of the stats frontend: HAProxy itself is up. It does
          # not depend on the replicas (a balancer with one replica down
          # still routes the others' vehicles).
          readinessProbe:
            httpGet:
              path: /healthz
              port: stats
            periodSeconds: 5
            failureThreshold: 2
          livenessProbe:
            httpGet:
              path: /healthz
              port: stats
            periodSeconds: 10
            failureThreshold: 3
          resources:
            requests:
              cpu: 500m
              memory: 256Mi
            limits:
              cpu: "1"
              memory: 512Mi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: config
              mountPath: /usr/local/etc/haproxy
              readOnly: true
      volumes:
        - name: config
          configMap:
            name: blindspot-haproxy
