# MongoDB for the job store: one replica with its own volume, reached through a
# headless Service as mongodb-0.mongodb.sim-ctrl.svc.cluster.local.
apiVersion: v1
kind: Service
metadata:
  name: mongodb
  namespace: sim-ctrl
  labels:
    app: mongodb
    app.kubernetes.io/part-of: sim-ctrl
spec:
  clusterIP: None
  selector:
    app: mongodb
  ports:
    - name: mongodb
      port: 27017
      targetPort: 27017
      protocol: TCP
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: mongodb
  namespace: sim-ctrl
  labels:
    app: mongodb
    app.kubernetes.io/part-of: sim-ctrl
spec:
  serviceName: mongodb
  replicas: 1
  selector:
    matchLabels:
      app: mongodb
  template:
    metadata:
      labels:
        app: mongodb
    spec:
      automountServiceAccountToken: false
      securityContext:
        runAsNonRoot: true
        runAsUser: 999
        runAsGroup: 999
        fsGroup: 999
      containers:
        - name: mongodb
          image: mongo:7.0
          args: ["--bind_ip_all"]
          ports:
            - name: mongodb
              containerPort: 27017
              protocol: TCP
          readinessProbe:
            tcpSocket:
              port: 27017
            periodSeconds: 5
          resources:
            requests:
              cpu: 500m
              memory: 1Gi
            limits:
              cpu: "2"
              memory: 2Gi
          securityContext:
            allowPrivilegeEscalation: false
          volumeMounts:
            - name: data
              mountPath: /data/db
  volumeClaimTemplates:
    - metadata:
        name: data
      spec:
        accessModes: ["ReadWriteOnce"]
        resources:
          requests:
            storage: 10Gi
