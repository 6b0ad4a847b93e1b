# dino on Kubernetes, training on CPUs:
#   dino secrets --dir deploy/kubernetes/secrets --kustomize     the credentials, once
#   kubectl apply -k deploy/kubernetes                           (gpu/: the learner on a GPU)
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources: [base]
components: [secrets]
