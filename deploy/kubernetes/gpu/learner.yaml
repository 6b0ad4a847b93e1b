# One GPU for the learner, which only nodes that have one can give (device plugin's
# nvidia.com/gpu), tolerating the taint GPU nodes often carry; --device auto takes it.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: learner
spec:
  template:
    spec:
      tolerations:
        - {key: nvidia.com/gpu, operator: Exists, effect: NoSchedule}
      containers:
        - name: learner
          env:
            - {name: DINO_DEVICE, value: auto}
          resources:
            requests: {nvidia.com/gpu: 1}
            limits: {nvidia.com/gpu: 1}
