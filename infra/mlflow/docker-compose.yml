# A local full stack: an S3-compatible store (minio), PostgreSQL, the MLflow server (basic-auth,
# artifacts proxied to minio) and a Ray head with the Jobs API, the same shape as a cluster.
#
#   cp infra/mlflow/.env.example infra/mlflow/.env        # then fill in the values
#   docker compose -f infra/mlflow/docker-compose.yml up -d --build
#   open http://127.0.0.1:5000 (MLflow, user admin), http://127.0.0.1:8265 (Ray), http://127.0.0.1:9001 (minio)
#
# Secrets come from infra/mlflow/.env through ${VAR:?} interpolation; compose refuses to start
# when one is missing. Nothing here holds a value.
name: dasp

services:
  minio:
    image: minio/minio:RELEASE.2025-04-22T22-12-26Z
    command: server /data --console-address :9001
    environment:
      MINIO_ROOT_USER: ${MINIO_ROOT_USER:?set in infra/mlflow/.env}
      MINIO_ROOT_PASSWORD: ${MINIO_ROOT_PASSWORD:?set in infra/mlflow/.env}
    ports: ["127.0.0.1:9000:9000", "127.0.0.1:9001:9001"]
    volumes: [minio-data:/data]
    healthcheck:
      test: ["CMD", "mc", "ready", "local"]
      interval: 5s
      retries: 20

  # Creates the buckets once: dasp-data (shards), dasp-runs (Ray checkpoints), dasp-mlflow (artifacts).
  minio-init:
    image: minio/mc:RELEASE.2025-04-16T18-13-26Z
    depends_on:
      minio: {condition: service_healthy}
    environment:
      MINIO_ROOT_USER: ${MINIO_ROOT_USER:?set in infra/mlflow/.env}
      MINIO_ROOT_PASSWORD: ${MINIO_ROOT_PASSWORD:?set in infra/mlflow/.env}
    entrypoint: ["/bin/sh", "-c"]
    command:
      - >-
        mc alias set local http://minio:9000 "$$MINIO_ROOT_USER" "$$MINIO_ROOT_PASSWORD" &&
        mc mb --ignore-existing local/dasp-data local/dasp-runs local/dasp-mlflow
    restart: "no"

  postgres:
    image: postgres:17
    environment:
      POSTGRES_USER: mlflow
      POSTGRES_DB: mlflow
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:?set in infra/mlflow/.env}
    volumes:
      - postgres-data:/var/lib/postgresql/data
      - ./initdb:/docker-entrypoint-initdb.d:ro
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U mlflow -d mlflow"]
      interval: 5s
      retries: 20

  mlflow:
    build: {context: ., dockerfile: Dockerfile}
    image: dasp-mlflow:3.18.0
    depends_on:
      postgres: {condition: service_healthy}
      minio-init: {condition: service_completed_successfully}
    environment:
      POSTGRES_HOST: postgres
      POSTGRES_USER: mlflow
      POSTGRES_DB: mlflow
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:?set in infra/mlflow/.env}
      MLFLOW_AUTH_ADMIN_USERNAME: admin
      MLFLOW_AUTH_ADMIN_PASSWORD: ${MLFLOW_AUTH_ADMIN_PASSWORD:?set in infra/mlflow/.env}
      MLFLOW_FLASK_SERVER_SECRET_KEY: ${MLFLOW_FLASK_SERVER_SECRET_KEY:?set in infra/mlflow/.env}
      MLFLOW_ARTIFACTS_DESTINATION: s3://dasp-mlflow/artifacts
      MLFLOW_S3_ENDPOINT_URL: http://minio:9000
      AWS_ACCESS_KEY_ID: ${MINIO_ROOT_USER:?set in infra/mlflow/.env}
      AWS_SECRET_ACCESS_KEY: ${MINIO_ROOT_PASSWORD:?set in infra/mlflow/.env}
      # Host headers the server answers (MLflow 3 rejects unknown hosts: DNS-rebinding guard).
      MLFLOW_SERVER_ALLOWED_HOSTS: "mlflow:*,localhost:*,127.0.0.1:*"
    ports: ["127.0.0.1:5000:5000"]
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:5000/health')"]
      interval: 5s
      retries: 30

  # A one-node Ray cluster in the dasp image (CPU variant): submit to http://127.0.0.1:8265.
  ray-head:
    build:
      context: ../..
      dockerfile: infra/docker/Dockerfile
      args: {RAY_IMAGE: "rayproject/ray:2.61.0-py311-cpu"}
    image: dasp:0.1.0-cpu
    depends_on:
      mlflow: {condition: service_healthy}
    command: >-
      ray start --head --port=6379 --dashboard-host=0.0.0.0 --dashboard-port=8265
      --num-cpus=${RAY_NUM_CPUS:-4} --block
    shm_size: 4gb
    environment:
      MLFLOW_TRACKING_URI: http://mlflow:5000
      MLFLOW_TRACKING_USERNAME: ${MLFLOW_TRACKING_USERNAME:-dasp-ray}
      MLFLOW_TRACKING_PASSWORD: ${MLFLOW_TRACKING_PASSWORD:?set in infra/mlflow/.env}
      AWS_ENDPOINT_URL: http://minio:9000
      MLFLOW_S3_ENDPOINT_URL: http://minio:9000
      AWS_REGION: us-east-1
      # Cluster-side S3 keys (the local stand-in for an instance profile / IRSA).
      AWS_ACCESS_KEY_ID: ${MINIO_ROOT_USER:?set in infra/mlflow/.env}
      AWS_SECRET_ACCESS_KEY: ${MINIO_ROOT_PASSWORD:?set in infra/mlflow/.env}
    ports: ["127.0.0.1:8265:8265"]

volumes:
  minio-data:
  postgres-data:
