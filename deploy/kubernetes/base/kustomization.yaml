# dino on Kubernetes: a Zenoh router, the replay, the learner and the actors, with the
# images and settings of docker-compose.yml. Deploy ../ (or ../gpu), which adds the Secrets.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - router.yaml
  - replay.yaml
  - learner.yaml
  - actor.yaml
configMapGenerator:
  - name: dino-settings
    envs: [settings.env]
patches:
  - path: pod-defaults.yaml
    target: {kind: Deployment|StatefulSet}
labels:
  - pairs: {app.kubernetes.io/part-of: dino}
    includeTemplates: true
# The images docker/Dockerfile builds, tagged with the project's version (pyproject.toml):
#   DINO_TAG=0.1.0 docker compose build
images:
  - {name: dino/router, newTag: 0.1.0}
  - {name: dino/replay, newTag: 0.1.0}
  - {name: dino/learner, newTag: 0.1.0}
  - {name: dino/actor, newTag: 0.1.0}
