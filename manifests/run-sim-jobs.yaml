# The runners: a batch Job of `parallelism` pods, each running run-sim-jobs with the
# kubernetes backend until no game of the tournament is left. Each pod names itself
# in the store with its pod name (downward API). The Job is created suspended: create
# the tournament first, set its name (SIM_CTRL_TOURNAMENT below, or
# `kubectl -n sim-ctrl set env job/run-sim-jobs SIM_CTRL_TOURNAMENT=...`), then
# `kubectl -n sim-ctrl patch job run-sim-jobs -p '{"spec":{"suspend":false}}'`.
apiVersion: batch/v1
kind: Job
metadata:
  name: run-sim-jobs
  namespace: sim-ctrl
  labels:
    app: run-sim-jobs
    app.kubernetes.io/part-of: sim-ctrl
spec:
  suspend: true
  parallelism: 4
  backoffLimit: 6
  template:
    metadata:
      labels:
        app: run-sim-jobs
    spec:
      serviceAccountName: sim-ctrl-runner
      restartPolicy: OnFailure
      securityContext:
        runAsNonRoot: true
        runAsUser: 65532
        runAsGroup: 65532
      containers:
        - name: run-sim-jobs
          image: sim-ctrl/controller:latest
          imagePullPolicy: IfNotPresent
          command: ["run-sim-jobs"]
          args: ["--no-progress"]
          env:
            - name: SIM_CTRL_DB
              valueFrom:
                secretKeyRef:
                  name: sim-ctrl-store
                  key: url
            - name: SIM_CTRL_BACKEND
              value: kubernetes
            - name: SIM_CTRL_TOURNAMENT
              value: Cup
            - name: SIM_CTRL_RUN_AT_MOST
              value: "10000"
            - name: SIM_CTRL_RETAIN_LOGS
              value: "true"
            - name: SIM_CTRL_LOGS
              value: /var/log/sim-ctrl
            - name: SIM_CTRL_WORKER
              valueFrom:
                fieldRef:
                  fieldPath: metadata.name
          resources:
            requests:
              cpu: 250m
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
            - name: logs
              mountPath: /var/log/sim-ctrl
            - name: tmp
              mountPath: /tmp
      volumes:
        # Retained game logs live as long as the runner pod; mount a
        # ReadWriteMany volume claim here to keep them.
        - name: logs
          emptyDir: {}
        - name: tmp
          emptyDir: {}
