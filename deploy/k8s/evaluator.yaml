# The evaluator: evaluates every Nth new weights version and writes its reports (and the
# best weights) to its own volume, which need not share a node with the learner's.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: warpzone-eval
spec:
  accessModes: [ReadWriteOnce]
  resources:
    requests: {storage: 5Gi}
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: evaluator
  labels: {app.kubernetes.io/name: warpzone, app.kubernetes.io/component: evaluator}
spec:
  replicas: 1
  strategy: {type: Recreate}
  selector:
    matchLabels: {app.kubernetes.io/name: warpzone, app.kubernetes.io/component: evaluator}
  template:
    metadata:
      labels: {app.kubernetes.io/name: warpzone, app.kubernetes.io/component: evaluator}
      annotations: {prometheus.io/scrape: "true", prometheus.io/port: "9104", prometheus.io/path: /metrics}
    spec:
      securityContext: {runAsUser: 10001, runAsGroup: 10001, fsGroup: 10001}
      containers:
        - name: evaluator
          image: warpzone
          args:
            - eval
            - --from=https://learner:50052
            - --continuous=50
            - --episodes=10
            - --out=/runs/eval
            - --metrics-listen=0.0.0.0:9104
          ports:
            - {name: metrics, containerPort: 9104}
          env:
            - {name: WARPZONE_PRESET, value: ddqn-1-1}
            # TLS and the token from the warpzone-secrets Secret (`warpzone certs`, README).
            - {name: WARPZONE_TOKEN_FILE, value: /secrets/token}
            - {name: WARPZONE_TLS_CA, value: /secrets/ca.pem}
            # Only the learner and its evaluators hold this one (evaluation reports).
            - {name: WARPZONE_EVAL_TOKEN_FILE, value: /eval-secrets/eval-token}
          resources:
            requests: {cpu: "1", memory: 1Gi}
          volumeMounts:
            - {name: secrets, mountPath: /secrets, readOnly: true}
            - {name: eval-secrets, mountPath: /eval-secrets, readOnly: true}
            - {name: rom, mountPath: /assets, readOnly: true}
            - {name: runs, mountPath: /runs}
      volumes:
        - name: secrets
          secret: {secretName: warpzone-secrets, defaultMode: 288}  # 0440: owner and fsGroup
        - name: eval-secrets
          secret: {secretName: warpzone-eval-token, defaultMode: 288}
        - name: rom
          configMap: {name: warpzone-rom}
        - name: runs
          persistentVolumeClaim: {claimName: warpzone-eval}
