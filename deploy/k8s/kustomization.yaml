# kubectl apply -k deploy/k8s
# Set the image you pushed (docker build -f deploy/Dockerfile ...):
#   cd deploy/k8s && kustomize edit set image blindspot=REGISTRY/blindspot:TAG
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: blindspot
resources:
  - namespace.yaml
  - service.yaml
  - statefulset.yaml
  - pdb.yaml
  - haproxy-configmap.yaml
  - haproxy.yaml
images:
  - name: blindspot
    newTag: "0.1.0"
