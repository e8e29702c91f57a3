# The service: every replica serves every session; sessions and maps live in PostgreSQL, whose
# URL comes from the Secret mrta-store (store-secret.yaml). Clients authenticate with API keys
# from the Secret mrta-keys (keys-secret.yaml), mounted as a file the server re-reads when the
# Secret changes.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: mrta
  labels: {app: mrta}
spec:
  replicas: 2
  selector:
    matchLabels: {app: mrta}
  template:
    metadata:
      labels: {app: mrta}
    spec:
      terminationGracePeriodSeconds: 30
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
      containers:
        - name: mrta
          image: mrta:latest
          args: ["--http", "0.0.0.0:8080", "--models-dir", "/srv/mrta/models"]
          ports:
            - {name: http, containerPort: 8080}
          env:
            - {name: MRTA_MAX_SESSIONS, value: "1000"}
            - {name: MRTA_CONCURRENCY, value: "64"}
            - {name: MRTA_JSON_LOGS, value: "true"}
            - name: MRTA_STORE
              valueFrom:
                secretKeyRef: {name: mrta-store, key: url}
            - {name: MRTA_KEYS_FILE, value: /etc/mrta/keys.toml}
            - {name: RUST_LOG, value: info}
          readinessProbe:
            httpGet: {path: /readyz, port: http}
            periodSeconds: 5
          livenessProbe:
            httpGet: {path: /healthz, port: http}
            periodSeconds: 10
            failureThreshold: 3
          resources:
            requests: {cpu: "1", memory: 512Mi}
            limits: {cpu: "2", memory: 2Gi}
          volumeMounts:
            - {name: models, mountPath: /srv/mrta/models, readOnly: true}
            - {name: keys, mountPath: /etc/mrta, readOnly: true}
      volumes:
        - name: models
          persistentVolumeClaim: {claimName: mrta-models}
        - name: keys
          secret: {secretName: mrta-keys}
