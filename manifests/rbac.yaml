# The runner's account: exactly the verbs the Kubernetes backend uses
# (sim_ctrl.runner.backends.kubernetes.API_PERMISSIONS; a test keeps the two equal).
# A ClusterRole because every game lives in a namespace of its own.
apiVersion: v1
kind: ServiceAccount
metadata:
  name: sim-ctrl-runner
  namespace: sim-ctrl
  labels:
    app.kubernetes.io/part-of: sim-ctrl
---
apiVersion: rbac.authorization.k8s.io/v1
kind: ClusterRole
metadata:
  name: sim-ctrl-runner
  labels:
    app.kubernetes.io/part-of: sim-ctrl
rules:
  - apiGroups: [""]
    resources: ["namespaces"]
    verbs: ["create", "delete", "get", "list"]
  - apiGroups: [""]
    resources: ["pods"]
    verbs: ["create", "deletecollection", "list", "watch"]
  - apiGroups: [""]
    resources: ["pods/log"]
    verbs: ["get"]
  - apiGroups: [""]
    resources: ["services"]
    verbs: ["create"]
  - apiGroups: [""]
    resources: ["configmaps"]
    verbs: ["create"]
  # get: the image pull secrets of the runner's namespace, copied into each game's
  - apiGroups: [""]
    resources: ["secrets"]
    verbs: ["create", "get"]
  - apiGroups: ["networking.k8s.io"]
    resources: ["networkpolicies"]
    verbs: ["create"]
---
apiVersion: rbac.authorization.k8s.io/v1
kind: ClusterRoleBinding
metadata:
  name: sim-ctrl-runner
  labels:
    app.kubernetes.io/part-of: sim-ctrl
roleRef:
  apiGroup: rbac.authorization.k8s.io
  kind: ClusterRole
  name: sim-ctrl-runner
subjects:
  - kind: ServiceAccount
    name: sim-ctrl-runner
    namespace: sim-ctrl
