# Everything of deploy/k8s lives in this namespace (the balancer's replica
# addresses name it: blindspot-N.blindspot-headless.blindspot.svc...).
apiVersion: v1
kind: Namespace
metadata:
  name: blindspot
  labels:
    app.kubernetes.io/part-of: blindspot
