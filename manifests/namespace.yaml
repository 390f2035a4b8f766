# The namespace the tournament's own services live in: the run-sim-jobs Job, MongoDB,
# the dev pod. Each game gets a namespace of its own (sim-t-000001-...), made by the runner.
apiVersion: v1
kind: Namespace
metadata:
  name: sim-ctrl
  labels:
    app.kubernetes.io/part-of: sim-ctrl
