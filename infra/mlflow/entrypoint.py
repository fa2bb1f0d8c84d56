"""Start `mlflow server --app-name basic-auth` with its secrets taken from the environment.

Kubernetes Secrets (or docker-compose's .env) provide POSTGRES_PASSWORD and
MLFLOW_AUTH_ADMIN_PASSWORD as env vars; this script builds the two database URIs from them
(URL-quoted), writes the basic-auth config to a private temporary file, and execs the server.
No password appears in a manifest, on the command line, or in `ps`.

Environment (defaults in brackets):
  MLFLOW_BACKEND_STORE_URI   full tracking-store URI; else built from POSTGRES_*:
  POSTGRES_HOST [postgres], POSTGRES_PORT [5432], POSTGRES_USER [mlflow], POSTGRES_PASSWORD,
  POSTGRES_DB [mlflow], MLFLOW_AUTH_DB [mlflow_auth] (the basic-auth user store)
  MLFLOW_AUTH_DATABASE_URI   full user-store URI, instead of the POSTGRES_* one
  MLFLOW_AUTH_ADMIN_USERNAME [admin], MLFLOW_AUTH_ADMIN_PASSWORD (read by MLflow itself)
  MLFLOW_FLASK_SERVER_SECRET_KEY  the auth app's CSRF key (same on every replica)
  MLFLOW_AUTH_DEFAULT_PERMISSION [READ]
  MLFLOW_AUTH_CACHE_TTL_SECONDS [60]  how long a worker trusts a checked password; 0 checks
      every request. Each check is a scrypt hash (0.11 s of CPU here), and a training run
      makes one request per logged batch; a password change or deleted user takes effect on
      the other workers within this time
  MLFLOW_ARTIFACTS_DESTINATION  e.g. s3://dasp-mlflow/artifacts (proxied: clients need no S3 keys)
Arguments are passed on to `mlflow server`.
"""

import os
import sys
import tempfile
from urllib.parse import quote


def pg_uri(database: str) -> str:
    password = os.environ.get("POSTGRES_PASSWORD")
    if not password:
        sys.exit("mlflow-entrypoint: POSTGRES_PASSWORD is not set (mount it from a Secret)")
    user = quote(os.environ.get("POSTGRES_USER", "mlflow"), safe="")
    host = os.environ.get("POSTGRES_HOST", "postgres")
    port = os.environ.get("POSTGRES_PORT", "5432")
    return f"postgresql://{user}:{quote(password, safe='')}@{host}:{port}/{database}"


def auth_cache_ttl_seconds(env) -> int:
    raw = env.get("MLFLOW_AUTH_CACHE_TTL_SECONDS", "60")
    if not raw.isdigit():
        sys.exit(f"mlflow-entrypoint: MLFLOW_AUTH_CACHE_TTL_SECONDS={raw!r} is not a whole number of seconds")
    return int(raw)


def main() -> None:
    env = os.environ
    if not env.get("MLFLOW_BACKEND_STORE_URI"):
        env["MLFLOW_BACKEND_STORE_URI"] = pg_uri(env.get("POSTGRES_DB", "mlflow"))
    auth_uri = env.get("MLFLOW_AUTH_DATABASE_URI") or pg_uri(env.get("MLFLOW_AUTH_DB", "mlflow_auth"))
    env.setdefault("MLFLOW_AUTH_ADMIN_USERNAME", "admin")
    if not env.get("MLFLOW_AUTH_ADMIN_PASSWORD"):
        sys.exit("mlflow-entrypoint: MLFLOW_AUTH_ADMIN_PASSWORD is not set (mount it from a Secret)")
    if not env.get("MLFLOW_FLASK_SERVER_SECRET_KEY"):
        sys.exit("mlflow-entrypoint: MLFLOW_FLASK_SERVER_SECRET_KEY is not set (mount it from a Secret)")
    cache_ttl = auth_cache_ttl_seconds(env)
    fd, ini = tempfile.mkstemp(prefix="basic_auth_", suffix=".ini")  # mode 0600
    with os.fdopen(fd, "w") as f:
        f.write(
            "[mlflow]\n"
            f"default_permission = {env.get('MLFLOW_AUTH_DEFAULT_PERMISSION', 'READ')}\n"
            f"database_uri = {auth_uri.replace('%', '%%')}\n"
            "authorization_function = mlflow.server.auth:authenticate_request_basic_auth\n"
            f"auth_cache_ttl_seconds = {cache_ttl}\n"
        )
    env["MLFLOW_AUTH_CONFIG_PATH"] = ini
    env.setdefault("MLFLOW_SERVER_ENABLE_JOB_EXECUTION", "false")  # 0.5 GB instead of 2 GB
    args = ["mlflow", "server", "--app-name", "basic-auth", "--host", "0.0.0.0", "--port", "5000"]
    if env.get("MLFLOW_ARTIFACTS_DESTINATION"):
        args += ["--serve-artifacts"]
    os.execvp("mlflow", args + sys.argv[1:])


if __name__ == "__main__":
    main()
