# The service: every replica serves every session; sessions and maps live in PostgreSQL, whose
# URL comes from the Secret mrta-store (store-secret.yaml). Clients authenticate with API keys
# from the Secret mrta-keys (keys-secret.yaml), mounted as a file the server re-reads when the
# Secret changes. The maps and models are the image's own (a new model ships in a new image);
# no volume is mounted over them.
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
      annotations:
        # for a Prometheus that discovers pods by annotation: the metrics port, open and
        # plain HTTP (MRTA_METRICS_HTTP), which the Service does not expose outside the cluster
        prometheus.io/scrape: "true"
        prometheus.io/port: "9090"
        prometheus.io/path: /metrics
    spec:
      # longer than the preStop pause and the server's drain (shutdown_grace_s, 30 s) together
      terminationGracePeriodSeconds: 45
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
      containers:
        - name: mrta
          image: mrta:latest
          ports:
            - {name: http, containerPort: 8080}
            - {name: grpc, containerPort: 50051}
            - {name: metrics, containerPort: 9090}
          env:
            - {name: MRTA_HTTP, value: "0.0.0.0:8080"}
            - {name: MRTA_GRPC, value: "0.0.0.0:50051"}
            - {name: MRTA_METRICS_HTTP, value: "0.0.0.0:9090"}
            - {name: MRTA_MAX_SESSIONS, value: "1000"}
            - {name: MRTA_CONCURRENCY, value: "64"}
            - {name: MRTA_JSON_LOGS, value: "true"}
            - {name: MRTA_SHUTDOWN_GRACE_S, value: "30"}
            - name: MRTA_STORE
              valueFrom:
                secretKeyRef: {name: mrta-store, key: url}
            - {name: MRTA_KEYS, value: /etc/mrta/keys.toml}
            - {name: RUST_LOG, value: info}
          # the gRPC health service says SERVING once the server is ready
          startupProbe:
            grpc: {port: 50051}
            periodSeconds: 2
            failureThreshold: 60
          readinessProbe:
            httpGet: {path: /readyz, port: http}
            periodSeconds: 5
          livenessProbe:
            httpGet: {path: /healthz, port: http}
            periodSeconds: 10
            failureThreshold: 3
          lifecycle:
            # the endpoints controller and the load balancers stop sending new connections
            # before SIGTERM closes the listeners
            preStop:
              exec:
                command: ["sleep", "5"]
          resources:
            requests: {cpu: "1", memory: 512Mi}
            limits: {cpu: "2", memory: 2Gi}
          volumeMounts:
            - {name: keys, mountPath: /etc/mrta, readOnly: true}
      volumes:
        - name: keys
          secret: {secretName: mrta-keys}
