# The learner: one replica on a GPU node, serving weights to actors and evaluators. Its run
# directory (checkpoints, TensorBoard events) is a persistent volume, and --resume continues
# from the newest checkpoint after a restart.
apiVersion: v1
kind: Service
metadata:
  name: learner
  labels: {app.kubernetes.io/name: warpzone, app.kubernetes.io/component: learner}
spec:
  selector: {app.kubernetes.io/name: warpzone, app.kubernetes.io/component: learner}
  ports:
    - {name: grpc, port: 50052, targetPort: grpc}
    - {name: metrics, port: 9102, targetPort: metrics}
---
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: warpzone-runs
spec:
  accessModes: [ReadWriteOnce]
  resources:
    requests: {storage: 20Gi}
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: learner
  labels: {app.kubernetes.io/name: warpzone, app.kubernetes.io/component: learner}
spec:
  replicas: 1
  # One learner owns the run directory: never two at once.
  strategy: {type: Recreate}
  selector:
    matchLabels: {app.kubernetes.io/name: warpzone, app.kubernetes.io/component: learner}
  template:
    metadata:
      labels: {app.kubernetes.io/name: warpzone, app.kubernetes.io/component: learner}
      annotations: {prometheus.io/scrape: "true", prometheus.io/port: "9102", prometheus.io/path: /metrics}
    spec:
      terminationGracePeriodSeconds: 60
      securityContext: {runAsUser: 10001, runAsGroup: 10001, fsGroup: 10001}
      containers:
        - name: learner
          # Build with --build-arg TORCH_FLAVOUR=cuda for the GPU.
          image: warpzone
          args:
            - learner
            - --listen=0.0.0.0:50052
            - --replay-addr=https://replay-server:50051
            - --metrics-listen=0.0.0.0:9102
            - --run-dir=/runs/learner
            - --resume
            - --set=learner.device=cuda
          env:
            - {name: WARPZONE_PRESET, value: ddqn-1-1}
            # TLS and the token from the warpzone-secrets Secret (`warpzone certs`, README).
            - {name: WARPZONE_TOKEN_FILE, value: /secrets/token}
            - {name: WARPZONE_TLS_CA, value: /secrets/ca.pem}
            # Only the learner and its evaluators hold this one (evaluation reports).
            - {name: WARPZONE_EVAL_TOKEN_FILE, value: /eval-secrets/eval-token}
            - {name: WARPZONE_TLS_CERT, value: /secrets/server.pem}
            - {name: WARPZONE_TLS_KEY, value: /secrets/server.key}
          ports:
            - {name: grpc, containerPort: 50052}
            - {name: metrics, containerPort: 9102}
          readinessProbe:
            exec: {command: [warpzone, health, "127.0.0.1:50052"]}
            periodSeconds: 5
          resources:
            requests: {cpu: "4", memory: 8Gi}
            limits: {nvidia.com/gpu: 1}
          volumeMounts:
            - {name: secrets, mountPath: /secrets, readOnly: true}
            - {name: eval-secrets, mountPath: /eval-secrets, readOnly: true}
            - {name: runs, mountPath: /runs}
      volumes:
        - name: secrets
          secret: {secretName: warpzone-secrets, defaultMode: 288}  # 0440: owner and fsGroup
        - name: eval-secrets
          secret: {secretName: warpzone-eval-token, defaultMode: 288}
        - name: runs
          persistentVolumeClaim: {claimName: warpzone-runs}
