# Any replica serves any session (they share the store), so the Service spreads requests
# freely. ClusterIP: put an Ingress or a LoadBalancer in front of http and grpc, never of
# metrics (open, no key).
apiVersion: v1
kind: Service
metadata:
  name: mrta
  labels: {app: mrta}
spec:
  selector: {app: mrta}
  ports:
    - {name: http, port: 80, targetPort: http}
    - {name: grpc, port: 50051, targetPort: grpc}
    - {name: metrics, port: 9090, targetPort: metrics}
