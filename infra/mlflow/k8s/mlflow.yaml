# The shared MLflow tracking server: basic-auth (`mlflow server --app-name basic-auth`),
# PostgreSQL backend, artifacts proxied to S3 (clients upload through the server, so Ray jobs
# need MLflow credentials but no S3 keys for artifacts).
#
# Image: infra/mlflow/Dockerfile, tagged dasp-mlflow:3.18.0 (push it to your registry).
# S3: IRSA on the service account below (EKS), or the optional Secret mlflow-s3.
apiVersion: v1
kind: ServiceAccount
metadata:
  name: mlflow
  namespace: mlflow
  annotations:
    eks.amazonaws.com/role-arn: arn:aws:iam::111122223333:role/dasp-mlflow-artifacts
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: mlflow
  namespace: mlflow
  labels: {app: mlflow}
spec:
  replicas: 1
  selector:
    matchLabels: {app: mlflow}
  template:
    metadata:
      labels: {app: mlflow}
    spec:
      serviceAccountName: mlflow
      containers:
        - name: mlflow
          image: dasp-mlflow:3.18.0
          ports:
            - {containerPort: 5000, name: http}
          env:
            - {name: POSTGRES_HOST, value: postgres.mlflow.svc.cluster.local}
            - {name: POSTGRES_USER, value: mlflow}
            - {name: POSTGRES_DB, value: mlflow}
            - name: POSTGRES_PASSWORD
              valueFrom: {secretKeyRef: {name: mlflow-postgres, key: password}}
            - {name: MLFLOW_AUTH_ADMIN_USERNAME, value: admin}
            - name: MLFLOW_AUTH_ADMIN_PASSWORD
              valueFrom: {secretKeyRef: {name: mlflow-auth, key: admin-password}}
            - name: MLFLOW_FLASK_SERVER_SECRET_KEY
              valueFrom: {secretKeyRef: {name: mlflow-auth, key: flask-secret-key}}
            - {name: MLFLOW_ARTIFACTS_DESTINATION, value: "s3://dasp-mlflow/artifacts"}
            - {name: AWS_REGION, value: us-east-1}
            # MLflow 3 answers only Host headers it knows (DNS-rebinding guard).
            - name: MLFLOW_SERVER_ALLOWED_HOSTS
              value: "mlflow.mlflow.svc.cluster.local:*,mlflow.mlflow.svc:*,mlflow.mlflow:*,mlflow:*,localhost:*,127.0.0.1:*"
          envFrom:
            - secretRef: {name: mlflow-s3, optional: true}
          readinessProbe:
            httpGet: {path: /health, port: http}
            periodSeconds: 10
          livenessProbe:
            httpGet: {path: /health, port: http}
            initialDelaySeconds: 60
            periodSeconds: 30
          resources:
            requests: {cpu: 500m, memory: 1Gi}
            limits: {cpu: "2", memory: 2Gi}
          securityContext:
            runAsNonRoot: true
            allowPrivilegeEscalation: false
---
apiVersion: v1
kind: Service
metadata:
  name: mlflow
  namespace: mlflow
spec:
  selector: {app: mlflow}
  ports:
    - {name: http, port: 5000, targetPort: http}
