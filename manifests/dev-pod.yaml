# A pod with the controller image for the organizer's commands inside the cluster:
#   kubectl -n sim-ctrl exec -it sim-ctrl-dev -- create-tournament --name Cup greedy pddl idle
#   kubectl -n sim-ctrl exec -it sim-ctrl-dev -- print-results --tournament Cup
# It talks to the store only (no Kubernetes API rights).
apiVersion: v1
kind: Pod
metadata:
  name: sim-ctrl-dev
  namespace: sim-ctrl
  labels:
    app: sim-ctrl-dev
    app.kubernetes.io/part-of: sim-ctrl
spec:
  automountServiceAccountToken: false
  securityContext:
    runAsNonRoot: true
    runAsUser: 65532
    runAsGroup: 65532
  containers:
    - name: dev
      image: sim-ctrl/controller:latest
      imagePullPolicy: IfNotPresent
      command: ["sleep", "infinity"]
      env:
        - name: SIM_CTRL_DB
          valueFrom:
            secretKeyRef:
              name: sim-ctrl-store
              key: url
      resources:
        requests:
          cpu: 100m
          memory: 128Mi
        limits:
          cpu: "1"
          memory: 512Mi
      securityContext:
        allowPrivilegeEscalation: false
        readOnlyRootFilesystem: true
        capabilities:
          drop: ["ALL"]
      volumeMounts:
        - name: tmp
          mountPath: /tmp
  volumes:
    - name: tmp
      emptyDir: {}
