# The learner: one replica with its own volume for checkpoints and MCAP logs.
# A restarted pod resumes the last checkpoint (--resume-if-present); SIGTERM
# makes it checkpoint and close its log, within terminationGracePeriodSeconds.
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: caadrl-learner
  namespace: caadrl
  labels: {app.kubernetes.io/name: caadrl, app.kubernetes.io/component: learner}
spec:
  replicas: 1
  serviceName: caadrl-learner
  selector:
    matchLabels: {app.kubernetes.io/name: caadrl, app.kubernetes.io/component: learner}
  template:
    metadata:
      labels: {app.kubernetes.io/name: caadrl, app.kubernetes.io/component: learner}
    spec:
      # A checkpoint of the default model takes well under a second; the
      # rest covers the final validation and closing the MCAP log.
      terminationGracePeriodSeconds: 120
      securityContext: {runAsUser: 10001, runAsNonRoot: true, fsGroup: 10001}
      containers:
        - name: learner
          image: caadrl:latest
          imagePullPolicy: IfNotPresent
          command: ["learner", "--config", "/config/run.toml", "--auth-token-file", "/secrets/token", "--resume-if-present"]
          ports:
            - {name: grpc, containerPort: 50051}
          resources:
            requests: {cpu: "2", memory: 2Gi}
            limits: {cpu: "4", memory: 8Gi}
          # The standard gRPC health service answers without the token.
          startupProbe:
            grpc: {port: 50051, service: caadrl.v1.Learner}
            periodSeconds: 5
            failureThreshold: 60
          readinessProbe:
            grpc: {port: 50051, service: caadrl.v1.Learner}
            periodSeconds: 10
          livenessProbe:
            grpc: {port: 50051, service: caadrl.v1.Learner}
            periodSeconds: 20
            failureThreshold: 6
          volumeMounts:
            - {name: data, mountPath: /data}
            - {name: config, mountPath: /config, readOnly: true}
            - {name: token, mountPath: /secrets, readOnly: true}
      volumes:
        - name: config
          configMap: {name: caadrl-run}
        - name: token
          secret: {secretName: caadrl-token}
  volumeClaimTemplates:
    - metadata:
        name: data
      spec:
        accessModes: [ReadWriteOnce]
        resources:
          requests: {storage: 10Gi}
---
apiVersion: v1
kind: Service
metadata:
  name: caadrl-learner
  namespace: caadrl
  labels: {app.kubernetes.io/name: caadrl, app.kubernetes.io/component: learner}
spec:
  selector: {app.kubernetes.io/name: caadrl, app.kubernetes.io/component: learner}
  ports:
    - {name: grpc, port: 50051, targetPort: grpc, appProtocol: grpc}
