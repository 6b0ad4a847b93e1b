# Each actor connects to its node's router on the node's loopback, with the actors'
# credential of hosts/nodes/. On the node's network a pod's hostname is the node's, so each
# actor's id is its pod's name.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: actor
spec:
  template:
    spec:
      hostNetwork: true
      dnsPolicy: ClusterFirstWithHostNet
      containers:
        - name: actor
          env:
            - {name: DINO_ROUTER, value: tcp/127.0.0.1:7447}
            - name: DINO_ID
              valueFrom: {fieldRef: {fieldPath: metadata.name}}
      volumes:
        - name: credentials
          secret: {secretName: dino-host-actor}
