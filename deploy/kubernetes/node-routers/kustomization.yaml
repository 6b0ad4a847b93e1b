# dino on Kubernetes with a router on every node, the actors of each node connected to it:
# a weights broadcast crosses to a node once, however many actors it runs.
#   dino secrets --dir deploy/kubernetes/secrets --host nodes --kustomize
#   kubectl apply -k deploy/kubernetes/node-routers
# The node routers and the actors are on the node's own network (hostNetwork): a pod has one
# interface, and a host's router must listen where its link to the run's router does not
# leave (dino router --connect), so they meet on the node's loopback.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources: [../base, node-router.yaml]
components: [../secrets, ../secrets/hosts/nodes]
patches:
  - path: router.yaml
  - path: actor.yaml
labels:
  - pairs: {app.kubernetes.io/part-of: dino}
    includeTemplates: true
# The node router runs as the run's router does: the router Deployment's user, image,
# resources and probes (dino-healthcheck listening 7447, its loopback's port).
replacements:
  - source: {kind: Deployment, name: router, fieldPath: spec.template.spec.securityContext}
    targets: [{select: {kind: DaemonSet, name: node-router}, fieldPaths: [spec.template.spec.securityContext], options: {create: true}}]
  - source: {kind: Deployment, name: router, fieldPath: spec.template.spec.automountServiceAccountToken}
    targets: [{select: {kind: DaemonSet, name: node-router}, fieldPaths: [spec.template.spec.automountServiceAccountToken], options: {create: true}}]
  - source: {kind: Deployment, name: router, fieldPath: spec.template.spec.containers.0.image}
    targets: [{select: {kind: DaemonSet, name: node-router}, fieldPaths: [spec.template.spec.containers.0.image], options: {create: true}}]
  - source: {kind: Deployment, name: router, fieldPath: spec.template.spec.containers.0.securityContext}
    targets: [{select: {kind: DaemonSet, name: node-router}, fieldPaths: [spec.template.spec.containers.0.securityContext], options: {create: true}}]
  - source: {kind: Deployment, name: router, fieldPath: spec.template.spec.containers.0.resources}
    targets: [{select: {kind: DaemonSet, name: node-router}, fieldPaths: [spec.template.spec.containers.0.resources], options: {create: true}}]
  - source: {kind: Deployment, name: router, fieldPath: spec.template.spec.containers.0.readinessProbe}
    targets: [{select: {kind: DaemonSet, name: node-router}, fieldPaths: [spec.template.spec.containers.0.readinessProbe], options: {create: true}}]
  - source: {kind: Deployment, name: router, fieldPath: spec.template.spec.containers.0.livenessProbe}
    targets: [{select: {kind: DaemonSet, name: node-router}, fieldPaths: [spec.template.spec.containers.0.livenessProbe], options: {create: true}}]
