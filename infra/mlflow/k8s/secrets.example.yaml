# EXAMPLE ONLY: placeholders, not credentials. Fill in a copy outside the repository and apply
# it yourself, or create the Secrets directly (kubectl create secret generic ... --from-literal),
# or sync them from your secret manager (External Secrets Operator, Sealed Secrets, Vault).
# kustomization.yaml does not include this file on purpose.
apiVersion: v1
kind: Secret
metadata:
  name: mlflow-postgres
  namespace: mlflow
type: Opaque
stringData:
  password: REPLACE_ME
---
apiVersion: v1
kind: Secret
metadata:
  name: mlflow-auth
  namespace: mlflow
type: Opaque
stringData:
  # The first start creates the `admin` user with this password; later changes go through
  # the MLflow auth API (it is ignored once the user exists).
  admin-password: REPLACE_ME  # at least 12 characters
  # The basic-auth app's CSRF key; the same for every replica (e.g. `openssl rand -hex 32`).
  flask-secret-key: REPLACE_ME
---
# Only without IRSA (e.g. minio or on-prem S3): the server's artifact-store keys.
apiVersion: v1
kind: Secret
metadata:
  name: mlflow-s3
  namespace: mlflow
type: Opaque
stringData:
  AWS_ACCESS_KEY_ID: REPLACE_ME
  AWS_SECRET_ACCESS_KEY: REPLACE_ME
