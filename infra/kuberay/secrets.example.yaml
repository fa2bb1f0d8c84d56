# EXAMPLE ONLY: placeholders, not credentials. Copy, fill in, and apply it out of band
# (never commit the filled copy):
#
#   cp infra/kuberay/secrets.example.yaml /secure/place/dasp-secrets.yaml   # edit the values
#   kubectl apply -f /secure/place/dasp-secrets.yaml
#
# or create them directly:
#   kubectl create secret generic dasp-mlflow-client \
#       --from-literal=username=dasp-ray --from-literal=password="$(read -rs p; echo $p)"
#
# The Ray pods reference these by name (secretKeyRef / envFrom, all optional), so manifests
# never hold a value.
apiVersion: v1
kind: Secret
metadata:
  name: dasp-mlflow-client
  labels:
    app.kubernetes.io/part-of: dasp
type: Opaque
stringData:
  # An MLflow basic-auth user with EDIT on the experiments (create it with the admin account).
  username: REPLACE_ME
  password: REPLACE_ME
---
# Only where IRSA / workload identity is not available (e.g. minio): static S3 keys.
apiVersion: v1
kind: Secret
metadata:
  name: dasp-s3
  labels:
    app.kubernetes.io/part-of: dasp
type: Opaque
stringData:
  AWS_ACCESS_KEY_ID: REPLACE_ME
  AWS_SECRET_ACCESS_KEY: REPLACE_ME
