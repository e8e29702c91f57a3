# The training sidecar as a Job: makes its data, trains with a recipe, exports, and leaves the
# model on the claim mrta-train-out (train-pvc.yaml). The image is deploy/Dockerfile.train;
# the benchmark maps the recipes read (MovingAI, not shipped in any image) come from the
# ConfigMap mrta-bench-maps:
#   kubectl create configmap mrta-bench-maps --from-file=maze-128-128-10.map \
#     --from-file=maze-128-128-2.map --from-file=den520d.map
apiVersion: batch/v1
kind: Job
metadata:
  name: mrta-train
spec:
  backoffLimit: 1
  template:
    spec:
      restartPolicy: Never
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
      containers:
        - name: train
          image: mrta-train:latest
          workingDir: /src
          command: ["/bin/sh", "-c"]
          # the glob is sorted: the edge graph and the card land before NAME.onnx
          args:
            - >-
              make data train-cpu CARGO=true &&
              mkdir -p /tmp/out &&
              training/.venv/bin/python -m mrta_train.export training/runs/cpu-basic/best.pt --out /tmp/out/e2an-trained.onnx &&
              for f in /tmp/out/*; do cp "$f" "/out/.$(basename "$f").tmp" && mv "/out/.$(basename "$f").tmp" "/out/$(basename "$f")"; done
          env:
            - {name: MRTA_BENCH_MAPS, value: /bench-maps}
          resources:
            requests: {cpu: "2", memory: 16Gi}
          volumeMounts:
            - {name: out, mountPath: /out}
            - {name: bench-maps, mountPath: /bench-maps, readOnly: true}
      volumes:
        - name: out
          persistentVolumeClaim: {claimName: mrta-train-out}
        - name: bench-maps
          configMap: {name: mrta-bench-maps}
