# The training sidecar as a Job: trains with a recipe, exports, and publishes the model into the
# shared volume by writing it under a temporary name and renaming it (servers never see half a
# file). The image is the repository with `make data` done and training/.venv installed.
apiVersion: batch/v1
kind: Job
metadata:
  name: mrta-train
spec:
  backoffLimit: 1
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: train
          image: mrta-train:latest
          workingDir: /src
          command: ["/bin/sh", "-c"]
          # the glob is sorted: the edge graph and the card land before NAME.onnx, the file the
          # servers look for
          args:
            - >-
              mkdir -p /tmp/out &&
              training/.venv/bin/python -m mrta_train.train --config training/configs/cpu-basic.json &&
              training/.venv/bin/python -m mrta_train.export training/runs/cpu-basic/best.pt --out /tmp/out/e2an-trained.onnx &&
              for f in /tmp/out/*; do cp "$f" "/models/.$(basename "$f").tmp" && mv "/models/.$(basename "$f").tmp" "/models/$(basename "$f")"; done
          resources:
            requests: {cpu: "2", memory: 16Gi}
          volumeMounts:
            - {name: models, mountPath: /models}
      volumes:
        - name: models
          persistentVolumeClaim: {claimName: mrta-models}
