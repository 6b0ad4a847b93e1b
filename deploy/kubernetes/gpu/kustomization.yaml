# dino on Kubernetes with the learner on a GPU node: kubectl apply -k deploy/kubernetes/gpu
# The learner's image is torch's CUDA build (docker/README.md, "A GPU learner").
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources: [../base]
components: [../secrets]
images:
  - {name: dino/learner, newTag: 0.1.0-cuda}
patches:
  - path: learner.yaml
