# Sessions are pinned to a replica: a fleet controller talks to the service from one address,
# so ClientIP affinity keeps all of its sessions on the replica that holds them.
apiVersion: v1
kind: Service
metadata:
  name: mrta
  labels: {app: mrta}
spec:
  selector: {app: mrta}
  ports:
    - {name: http, port: 80, targetPort: http}
  sessionAffinity: ClientIP
  sessionAffinityConfig:
    clientIP: {timeoutSeconds: 10800}
