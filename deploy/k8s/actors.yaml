# The actors: the replica count is the scaling knob
#   kubectl scale deployment/caadrl-actor -n caadrl --replicas 8
# Each actor retries a lost learner with backoff (0.5 s doubling to 10 s) and
# exits 0 when the learner finishes the run; SIGTERM stops it at once (its
# unsent batch is dropped; the learner never sees half a batch).
apiVersion: apps/v1
kind: Deployment
metadata:
  name: caadrl-actor
  namespace: caadrl
  labels: {app.kubernetes.io/name: caadrl, app.kubernetes.io/component: actor}
spec:
  replicas: 2
  selector:
    matchLabels: {app.kubernetes.io/name: caadrl, app.kubernetes.io/component: actor}
  template:
    metadata:
      labels: {app.kubernetes.io/name: caadrl, app.kubernetes.io/component: actor}
    spec:
      terminationGracePeriodSeconds: 30
      securityContext: {runAsUser: 10001, runAsNonRoot: true}
      containers:
        - name: actor
          image: caadrl:latest
          imagePullPolicy: IfNotPresent
          # --workers matches the CPU limit: one rollout thread per core.
          command: ["actor", "--learner", "http://caadrl-learner:50051", "--workers", "2", "--auth-token-file", "/secrets/token"]
          resources:
            requests: {cpu: "2", memory: 1Gi}
            limits: {cpu: "2", memory: 2Gi}
          volumeMounts:
            - {name: token, mountPath: /secrets, readOnly: true}
      volumes:
        - name: token
          secret: {secretName: caadrl-token}
