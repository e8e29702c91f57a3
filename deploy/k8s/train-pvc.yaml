# Where the training Job leaves its model (ReadWriteOnce: one Job writes it; the cluster's
# default StorageClass provisions it). The servers do not mount it: a model reaches them in a
# new image (deploy/README.md, "Publishing a model").
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: mrta-train-out
spec:
  accessModes: [ReadWriteOnce]
  resources:
    requests: {storage: 1Gi}
