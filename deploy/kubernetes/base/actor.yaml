# The actors: each replica is one headless Chromium, about one core.
#   kubectl scale deployment/actor --replicas=N
# No DINO_ID: each pod's id is its name (the image's default, its hostname), unique in the
# run; a pod that replaces another joins as a new actor and gets the newest weights.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: actor
  labels: {app.kubernetes.io/name: actor}
spec:
  replicas: 1
  selector:
    matchLabels: {app.kubernetes.io/name: actor}
  template:
    metadata:
      labels: {app.kubernetes.io/name: actor}
    spec:
      terminationGracePeriodSeconds: 15
      containers:
        - name: actor
          image: dino/actor
          env:
            - {name: DINO_ROUTER, value: tcp/router:7447}
            - {name: DINO_CREDENTIALS, value: /run/secrets/actor}
          envFrom:
            - configMapRef: {name: dino-settings}
          resources:
            requests: {cpu: "1", memory: 1Gi}
            limits: {cpu: "2", memory: 2Gi}
          readinessProbe:
            exec: {command: [dino-healthcheck, connected, "7447", process, chromium]}
            periodSeconds: 10
            timeoutSeconds: 5
          livenessProbe:
            exec: {command: [dino-healthcheck, connected, "7447", process, chromium]}
            initialDelaySeconds: 90
            periodSeconds: 30
            timeoutSeconds: 5
            failureThreshold: 3
          volumeMounts:
            - {name: shm, mountPath: /dev/shm}
            - {name: credentials, mountPath: /run/secrets, readOnly: true}
      volumes:
        - name: shm  # Chromium's shared memory, in RAM (it counts towards the memory limit)
          emptyDir: {medium: Memory, sizeLimit: 256Mi}
        - name: credentials
          secret: {secretName: dino-actor, defaultMode: 0440}
