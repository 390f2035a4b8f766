# kubectl apply -k manifests/   (docs/kubernetes.md walks through it)
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - namespace.yaml
  - rbac.yaml
  - store-secret.yaml
  - mongodb.yaml
  - run-sim-jobs.yaml
  - dev-pod.yaml
# images:
#   - name: sim-ctrl/controller
#     newName: registry.example.org:5000/sim-ctrl/controller
#     newTag: v1
