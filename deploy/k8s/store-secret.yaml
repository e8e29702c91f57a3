# The store's URL, with its password: replace it with your PostgreSQL's before applying (or
# create the Secret another way: kubectl create secret generic mrta-store --from-literal=url=...).
apiVersion: v1
kind: Secret
metadata:
  name: mrta-store
type: Opaque
stringData:
  url: postgres://mrta:CHANGE-ME@postgres.example.internal:5432/mrta
