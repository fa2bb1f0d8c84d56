# The identity of every Ray pod (head, workers, RayJob submitters).
#
# S3 access comes from the cluster, never from `dasp submit`:
#  - EKS: IRSA. Create an IAM role with read/write on the data and checkpoint buckets and a
#    trust policy for this service account, then put its ARN below
#    (`kubectl annotate serviceaccount dasp-ray eks.amazonaws.com/role-arn=... --overwrite`).
#  - GKE: workload identity (`iam.gke.io/gcp-service-account`), for gs:// URLs.
#  - Anywhere else (minio, on-prem): a Secret `dasp-s3` (see secrets.example.yaml); the pods
#    load it with envFrom and start without it when it does not exist.
apiVersion: v1
kind: ServiceAccount
metadata:
  name: dasp-ray
  labels:
    app.kubernetes.io/part-of: dasp
  annotations:
    eks.amazonaws.com/role-arn: arn:aws:iam::111122223333:role/dasp-ray-s3
