# The job store's URL, read by the runners and the dev pod (SIM_CTRL_DB).
# A template: change the URL when MongoDB runs elsewhere or needs credentials
# (mongodb://USER:PASSWORD@HOST:27017/sim_ctrl?authSource=admin).
apiVersion: v1
kind: Secret
metadata:
  name: sim-ctrl-store
  namespace: sim-ctrl
  labels:
    app.kubernetes.io/part-of: sim-ctrl
type: Opaque
stringData:
  url: mongodb://mongodb-0.mongodb.sim-ctrl.svc.cluster.local:27017/sim_ctrl
