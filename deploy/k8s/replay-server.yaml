# The replay server: one replica with a persistent volume for its checkpoints, so a
# rescheduled pod restores what it held.
apiVersion: v1
kind: Service
metadata:
  name: replay-server
  labels: {app.kubernetes.io/name: warpzone, app.kubernetes.io/component: replay-server}
spec:
  selector: {app.kubernetes.io/name: warpzone, app.kubernetes.io/component: replay-server}
  ports:
    - {name: grpc, port: 50051, targetPort: grpc}
    - {name: metrics, port: 9101, targetPort: metrics}
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: replay-server
  labels: {app.kubernetes.io/name: warpzone, app.kubernetes.io/component: replay-server}
spec:
  serviceName: replay-server
  replicas: 1
  selector:
    matchLabels: {app.kubernetes.io/name: warpzone, app.kubernetes.io/component: replay-server}
  template:
    metadata:
      labels: {app.kubernetes.io/name: warpzone, app.kubernetes.io/component: replay-server}
      annotations: {prometheus.io/scrape: "true", prometheus.io/port: "9101", prometheus.io/path: /metrics}
    spec:
      terminationGracePeriodSeconds: 60
      securityContext: {runAsUser: 10001, runAsGroup: 10001, fsGroup: 10001}
      containers:
        - name: replay-server
          image: warpzone
          args:
            - replay-server
            - --listen=0.0.0.0:50051
            - --metrics-listen=0.0.0.0:9101
            - --checkpoint-dir=/data/replay
          env:
            - {name: WARPZONE_PRESET, value: ddqn-1-1}
            # TLS and the token from the warpzone-secrets Secret (`warpzone certs`, README).
            - {name: WARPZONE_TOKEN_FILE, value: /secrets/token}
            - {name: WARPZONE_TLS_CA, value: /secrets/ca.pem}
            - {name: WARPZONE_TLS_CERT, value: /secrets/server.pem}
            - {name: WARPZONE_TLS_KEY, value: /secrets/server.key}
          ports:
            - {name: grpc, containerPort: 50051}
            - {name: metrics, containerPort: 9101}
          readinessProbe:
            exec: {command: [warpzone, health, "127.0.0.1:50051"]}
            periodSeconds: 5
          livenessProbe:
            exec: {command: [warpzone, health, "127.0.0.1:50051"]}
            initialDelaySeconds: 30
            periodSeconds: 10
          resources:
            requests: {cpu: "2", memory: 12Gi}
          volumeMounts:
            - {name: secrets, mountPath: /secrets, readOnly: true}
            - {name: replay-data, mountPath: /data}
      volumes:
        - name: secrets
          secret: {secretName: warpzone-secrets, defaultMode: 288}  # 0440: owner and fsGroup
  volumeClaimTemplates:
    - metadata:
        name: replay-data
      spec:
        accessModes: [ReadWriteOnce]
        resources:
          requests: {storage: 40Gi}
