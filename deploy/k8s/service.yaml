# Any replica serves any session (they share the store), so the Service spreads requests freely.
apiVersion: v1
kind: Service
metadata:
  name: mrta
  labels: {app: mrta}
spec:
  selector: {app: mrta}
  ports:
    - {name: http, port: 80, targetPort: http}
