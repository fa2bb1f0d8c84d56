# The MLflow tracking server: PostgreSQL backend, S3 artifact store, basic-auth.
#   docker build -t dasp-mlflow:3.18.0 infra/mlflow
FROM python:3.11-slim

# The `server` extra of pyproject.toml, exactly (tests/test_infra.py checks it): mlflow[auth]
# brings Flask-WTF for the basic-auth app; psycopg 3 is the driver SQLAlchemy 2.1 uses for
# postgresql://; boto3 for the proxied S3 artifacts.
RUN pip install --no-cache-dir "mlflow[auth]==3.18.0" "psycopg[binary]==3.3.10" "boto3==1.43.117" \
    && useradd --create-home --uid 1000 mlflow
COPY entrypoint.py /usr/local/bin/mlflow-entrypoint
USER mlflow
WORKDIR /home/mlflow
EXPOSE 5000
ENTRYPOINT ["python", "/usr/local/bin/mlflow-entrypoint"]
