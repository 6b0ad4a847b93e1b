# The Zenoh router: every other service connects to it by the Service's name, router:7447.
# It lets in only the users of the Secret dino-router, each limited to its own keys.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: router
  labels: {app.kubernetes.io/name: router}
spec:
  replicas: 1
  selector:
    matchLabels: {app.kubernetes.io/name: router}
  template:
    metadata:
      labels: {app.kubernetes.io/name: router}
    spec:
      terminationGracePeriodSeconds: 15
      containers:
        - name: router
          image: dino/router
          env:
            - {name: DINO_LISTEN, value: tcp/0.0.0.0:7447}
            - {name: DINO_USERS, value: /run/secrets/users}
          envFrom:
            - configMapRef: {name: dino-settings}
          ports:
            - {name: zenoh, containerPort: 7447}
          resources:
            requests: {cpu: 100m, memory: 128Mi}
            limits: {cpu: "1", memory: 512Mi}
          readinessProbe:
            exec: {command: [dino-healthcheck, listening, "7447"]}
            periodSeconds: 10
            timeoutSeconds: 5
          livenessProbe:
            exec: {command: [dino-healthcheck, listening, "7447"]}
            initialDelaySeconds: 20
            periodSeconds: 30
            timeoutSeconds: 5
            failureThreshold: 3
          volumeMounts:
            - {name: credentials, mountPath: /run/secrets, readOnly: true}
      volumes:
        - name: credentials
          secret: {secretName: dino-router, defaultMode: 0440}
---
apiVersion: v1
kind: Service
metadata:
  name: router
  labels: {app.kubernetes.io/name: router}
spec:
  selector: {app.kubernetes.io/name: router}
  ports:
    - {name: zenoh, port: 7447, targetPort: zenoh}
