# Models shared by the training Job (writes) and the servers (read; new models are picked up
# without a restart).
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: mrta-models
spec:
  accessModes: [ReadWriteMany]
  resources:
    requests: {storage: 1Gi}
