# Actors: stateless, scale with `kubectl scale deployment/actor --replicas=N`. Each names
# itself after its pod (--index=auto), so replicas never share replay streams; set
# WARPZONE_ACTORS near the replica count to spread the Ape-X epsilons.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: actor
  labels: {app.kubernetes.io/name: warpzone, app.kubernetes.io/component: actor}
spec:
  replicas: 8
  selector:
    matchLabels: {app.kubernetes.io/name: warpzone, app.kubernetes.io/component: actor}
  template:
    metadata:
      labels: {app.kubernetes.io/name: warpzone, app.kubernetes.io/component: actor}
      annotations: {prometheus.io/scrape: "true", prometheus.io/port: "9103", prometheus.io/path: /metrics}
    spec:
      terminationGracePeriodSeconds: 30
      securityContext: {runAsUser: 10001, runAsGroup: 10001, fsGroup: 10001}
      containers:
        - name: actor
          image: warpzone
          args:
            - actor
            - --replay-addr=https://replay-server:50051
            - --learner-addr=https://learner:50052
            - --index=auto
            - --metrics-listen=0.0.0.0:9103
          ports:
            - {name: metrics, containerPort: 9103}
          env:
            - {name: WARPZONE_PRESET, value: ddqn-1-1}
            - {name: WARPZONE_ACTORS, value: "8"}
            # TLS and the token from the warpzone-secrets Secret (`warpzone certs`, README).
            - {name: WARPZONE_TOKEN_FILE, value: /secrets/token}
            - {name: WARPZONE_TLS_CA, value: /secrets/ca.pem}
          resources:
            requests: {cpu: "1", memory: 1Gi}
            limits: {memory: 2Gi}
          volumeMounts:
            - {name: secrets, mountPath: /secrets, readOnly: true}
            - {name: rom, mountPath: /assets, readOnly: true}
      volumes:
        - name: secrets
          secret: {secretName: warpzone-secrets, defaultMode: 288}  # 0440: owner and fsGroup
        - name: rom
          configMap: {name: warpzone-rom}
