# The learner: one replica, on its own runs volume (the claim learner-runs) that holds the
# run's checkpoints, metrics.jsonl, episodes.jsonl and TensorBoard events under
# /data/runs/<run>/. It goes on from its checkpoint there after any restart (DINO_RESUME=auto,
# settings.env); Recreate: the old pod lets go of the volume before the new one starts.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: learner
  labels: {app.kubernetes.io/name: learner}
spec:
  replicas: 1
  strategy: {type: Recreate}
  selector:
    matchLabels: {app.kubernetes.io/name: learner}
  template:
    metadata:
      labels: {app.kubernetes.io/name: learner}
    spec:
      terminationGracePeriodSeconds: 15
      containers:
        - name: learner
          image: dino/learner
          env:
            - {name: DINO_ROUTER, value: tcp/router:7447}
            - {name: DINO_CREDENTIALS, value: /run/secrets/learner}
            - {name: DINO_RUNS_DIR, value: /data/runs}
          envFrom:
            - configMapRef: {name: dino-settings}
          resources:
            requests: {cpu: "1", memory: 1Gi}
            limits: {cpu: "2", memory: 4Gi}
          readinessProbe:
            exec: {command: [dino-healthcheck, connected, "7447"]}
            periodSeconds: 10
            timeoutSeconds: 5
          livenessProbe:
            exec: {command: [dino-healthcheck, connected, "7447"]}
            initialDelaySeconds: 60
            periodSeconds: 30
            timeoutSeconds: 5
            failureThreshold: 3
          volumeMounts:
            - {name: runs, mountPath: /data/runs}
            - {name: credentials, mountPath: /run/secrets, readOnly: true}
      volumes:
        - name: runs
          persistentVolumeClaim: {claimName: learner-runs}
        - name: credentials
          secret: {secretName: dino-learner, defaultMode: 0440}
---
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: learner-runs
  labels: {app.kubernetes.io/name: learner}
spec:
  accessModes: [ReadWriteOnce]
  resources:
    requests: {storage: 5Gi}
