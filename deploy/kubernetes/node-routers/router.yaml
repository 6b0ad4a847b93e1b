# The run's router lets the node routers (router.nodes, in users) do what their actors may:
# hosts/nodes/users beside its users file names them.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: router
spec:
  template:
    spec:
      volumes:
        - name: credentials
          secret: null
          projected:
            defaultMode: 0440
            sources:
              - secret: {name: dino-router}
              - secret: {name: dino-host-users, items: [{key: users, path: hosts/nodes/users}]}
