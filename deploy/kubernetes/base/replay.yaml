# The replay, a StatefulSet: each replica keeps its own runs volume (the claim
# runs-replay-<n>) across restarts and rescheduling, and goes on from its snapshot there,
# under /data/runs/<run>/replay/ (DINO_RESUME=auto, settings.env), as compose does. Each
# replica is one shard of the replay, the pod's ordinal; DINO_REPLAY_SHARDS (settings.env)
# is how many there are.
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: replay
  labels: {app.kubernetes.io/name: replay}
spec:
  replicas: 1
  podManagementPolicy: Parallel
  selector:
    matchLabels: {app.kubernetes.io/name: replay}
  template:
    metadata:
      labels: {app.kubernetes.io/name: replay}
    spec:
      terminationGracePeriodSeconds: 60  # it writes its snapshot on SIGTERM
      containers:
        - name: replay
          image: dino/replay
          env:
            - {name: DINO_ROUTER, value: tcp/router:7447}
            - {name: DINO_CREDENTIALS, value: /run/secrets/replay}
            - {name: DINO_RUNS_DIR, value: /data/runs}
            - name: DINO_SHARD  # the pod's ordinal: replay-0 is shard 0, replay-1 shard 1, ...
              valueFrom: {fieldRef: {fieldPath: "metadata.labels['apps.kubernetes.io/pod-index']"}}
            - name: DINO_SHARDS  # the shards the learner and the actors are told of
              valueFrom: {configMapKeyRef: {name: dino-settings, key: DINO_REPLAY_SHARDS}}
          envFrom:
            - configMapRef: {name: dino-settings}
          resources:
            # The default replay of 500,000 transitions holds 3.66 GB once full.
            requests: {cpu: 500m, memory: 4Gi}
            limits: {cpu: "1", memory: 5Gi}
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
        - name: credentials
          secret: {secretName: dino-replay, defaultMode: 0440}
  volumeClaimTemplates:
    - metadata:
        name: runs
      spec:
        accessModes: [ReadWriteOnce]
        resources:
          requests: {storage: 10Gi}
