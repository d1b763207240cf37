# NEAT on Kubernetes: `kubectl apply -k deploy/k8s/neat`. The workloads of deploy/k8s without
# the replay server (the learner coordinates generations and leases genomes to the actors)
# and without the evaluator (it follows published weights; a NEAT run publishes none: play
# the best genome with `warpzone eval --checkpoint RUN/neat/best-genome.json`), with the
# neat-1-1 preset. Each env patch first tests that index 0 is WARPZONE_PRESET, so a
# reordered base manifest fails the build instead of overwriting another variable.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - ..
patches:
  - patch: |-
      $patch: delete
      apiVersion: apps/v1
      kind: StatefulSet
      metadata: {name: replay-server}
  - patch: |-
      $patch: delete
      apiVersion: v1
      kind: Service
      metadata: {name: replay-server}
  - patch: |-
      $patch: delete
      apiVersion: apps/v1
      kind: Deployment
      metadata: {name: evaluator}
  - target: {kind: Deployment, name: learner}
    patch: |-
      - {op: test, path: /spec/template/spec/containers/0/env/0/name, value: WARPZONE_PRESET}
      - {op: replace, path: /spec/template/spec/containers/0/env/0/value, value: neat-1-1}
      - {op: test, path: /spec/template/spec/containers/0/args/2, value: "--replay-addr=https://replay-server:50051"}
      - {op: remove, path: /spec/template/spec/containers/0/args/2}
  - target: {kind: Deployment, name: actor}
    patch: |-
      - {op: test, path: /spec/template/spec/containers/0/env/0/name, value: WARPZONE_PRESET}
      - {op: replace, path: /spec/template/spec/containers/0/env/0/value, value: neat-1-1}
      - {op: test, path: /spec/template/spec/containers/0/args/1, value: "--replay-addr=https://replay-server:50051"}
      - {op: remove, path: /spec/template/spec/containers/0/args/1}
