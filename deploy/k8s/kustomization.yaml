# warpzone on Kubernetes: `kubectl apply -k deploy/k8s` after creating the ROM config map and
# the warpzone-secrets Secret (TLS and the token, made by `warpzone certs`), see README
# "Kubernetes"; pods do not start without it. Push the image built from
# deploy/Dockerfile to your registry and set it here.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: warpzone
resources:
  - namespace.yaml
  - replay-server.yaml
  - learner.yaml
  - actor.yaml
  - evaluator.yaml
images:
  - name: warpzone
    newName: warpzone
    newTag: latest
