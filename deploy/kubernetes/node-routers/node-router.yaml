# A router on every node, linked to the run's router (its Service, router:7447) as the user
# router.nodes, that the node's actors connect to on the node's loopback, 127.0.0.1:7447. It
# lets in the users of hosts/nodes/ alone (the actors) and never listens where its link
# leaves. What it runs with besides is the router Deployment's (kustomization.yaml).
apiVersion: apps/v1
kind: DaemonSet
metadata:
  name: node-router
  labels: {app.kubernetes.io/name: node-router}
spec:
  selector:
    matchLabels: {app.kubernetes.io/name: node-router}
  template:
    metadata:
      labels: {app.kubernetes.io/name: node-router}
    spec:
      hostNetwork: true
      dnsPolicy: ClusterFirstWithHostNet  # the Service's name still resolves
      terminationGracePeriodSeconds: 15
      containers:
        - name: node-router
          image: dino/router
          env:
            - {name: DINO_LISTEN, value: tcp/127.0.0.1:7447}
            - {name: DINO_CONNECT, value: tcp/router:7447}
            - {name: DINO_USERS, value: /run/secrets/host_users}
            - {name: DINO_CREDENTIALS, value: /run/secrets/host_router}
          envFrom:
            - configMapRef: {name: dino-settings}
          volumeMounts:
            - {name: credentials, mountPath: /run/secrets, readOnly: true}
      volumes:
        - name: credentials  # the files of compose's host-router, from hosts/nodes/
          projected:
            defaultMode: 0440
            sources:
              - secret: {name: dino-host-users, items: [{key: users, path: host_users}]}
              - secret: {name: dino-host-router, items: [{key: router, path: host_router}]}
