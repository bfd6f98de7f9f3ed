# Two Services:
#  - blindspot-headless: the StatefulSet's governing Service. It gives each
#    replica its DNS name (blindspot-N.blindspot-headless.blindspot.svc...),
#    which the balancer resolves. publishNotReadyAddresses: the names exist
#    while a replica starts, so HAProxy's own gRPC health check, not
#    Kubernetes readiness, decides when it takes calls.
#  - blindspot: what clients use (blindspot.blindspot.svc:50051), a
#    ClusterIP in front of the HAProxy pods, which hash each call onto the
#    replica of its vehicle. Clients never talk to a replica directly: a
#    plain ClusterIP onto the replicas would spread a vehicle's calls.
apiVersion: v1
kind: Service
metadata:
  name: blindspot-headless
  namespace: blindspot
  labels:
    app.kubernetes.io/name: blindspot
    app.kubernetes.io/component: planner
spec:
  clusterIP: None
  publishNotReadyAddresses: true
  selector:
    app.kubernetes.io/name: blindspot
    app.kubernetes.io/component: planner
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
      appProtocol: kubernetes.io/h2c
    - name: metrics
      port: 9464
      targetPort: metrics
---
apiVersion: v1
kind: Service
metadata:
  name: blindspot
  namespace: blindspot
  labels:
    app.kubernetes.io/name: blindspot
    app.kubernetes.io/component: balancer
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: blindspot
    app.kubernetes.io/component: balancer
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
      appProtocol: kubernetes.io/h2c
