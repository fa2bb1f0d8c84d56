# kubectl apply -k infra/mlflow/k8s   (create the Secrets first: secrets.example.yaml)
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - namespace.yaml
  - postgres.yaml
  - mlflow.yaml
