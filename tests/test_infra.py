"""The deployment files in infra/: schemas, required fields, images, and no inline secrets.

- infra/aws/cluster.yaml against the cluster-config JSON schema shipped inside `ray`;
- Kubernetes manifests: parsed with yaml.safe_load_all; standard kinds (and the pod templates
  inside the RayCluster / RayJob custom resources) against the Kubernetes OpenAPI schemas of
  `kubernetes-validate`, strictly; the KubeRay kinds for their required fields;
- every Ray image is the Dockerfile's tag; the compose file names the README's services.
"""

from __future__ import annotations

import json
import re
import shlex
from pathlib import Path

import jsonschema
import pytest
import ray
import yaml

REPO = Path(__file__).resolve().parents[1]
INFRA = REPO / "infra"
KUBERAY = INFRA / "kuberay"
MLFLOW_K8S = INFRA / "mlflow" / "k8s"
SECRETISH = re.compile(r"PASSWORD|SECRET|TOKEN|ACCESS_KEY|PRIVATE", re.I)


def project_version() -> str:
    m = re.search(r'^version = "([^"]+)"$', (REPO / "pyproject.toml").read_text(), re.M)
    assert m, "pyproject.toml has a version"
    return m.group(1)


def dockerfile() -> str:
    return (INFRA / "docker" / "Dockerfile").read_text()


def image_tag() -> str:
    """The tag the Dockerfile documents and labels: dasp:<DASP_VERSION>."""
    m = re.search(r"^ARG DASP_VERSION=(\S+)$", dockerfile(), re.M)
    assert m, "the Dockerfile declares ARG DASP_VERSION"
    return f"dasp:{m.group(1)}"


def docs(path: Path) -> list[dict]:
    with open(path) as f:
        return [d for d in yaml.safe_load_all(f) if d is not None]


def manifests(folder: Path) -> dict[str, list[dict]]:
    return {p.name: docs(p) for p in sorted(folder.glob("*.yaml"))}


def ray_cluster_specs() -> list[tuple[str, dict]]:
    """(where, RayCluster spec) for the RayCluster and every RayJob's rayClusterSpec."""
    out = []
    for name, ds in manifests(KUBERAY).items():
        for d in ds:
            if d.get("kind") == "RayCluster":
                out.append((name, d["spec"]))
            elif d.get("kind") == "RayJob":
                out.append((name, d["spec"]["rayClusterSpec"]))
    return out


def pod_templates(spec: dict) -> list[dict]:
    return [spec["headGroupSpec"]["template"]] + [g["template"] for g in spec["workerGroupSpecs"]]


# ------------------------------------------------------------------------- Dockerfile


def test_dockerfile_builds_on_the_ray_gpu_image_and_installs_the_project():
    text = dockerfile()
    assert "ARG RAY_IMAGE=rayproject/ray:2.61.0-py311-gpu" in text
    assert re.search(r"^FROM \$\{RAY_IMAGE\}$", text, re.M)
    assert re.search(r"pip install .*--no-deps \.", text), "the project itself is installed"
    for src in ("dasp", "pipeline", "jobs"):
        assert re.search(rf"^COPY .*\b{src} \./{src}$", text, re.M), src
    assert image_tag() == f"dasp:{project_version()}"
    assert f"-t {image_tag()} ." in text  # the documented build command uses the tag
    assert ray.__version__ in "rayproject/ray:2.61.0-py311-gpu"
    ignore = (INFRA / "docker" / "Dockerfile.dockerignore").read_text().split()
    assert ignore[ignore.index("**") + 1 :][:1] == ["!pyproject.toml"]  # deny all, then allow


# ------------------------------------------------------------------------- cluster launcher


@pytest.fixture(scope="module")
def launcher_schema() -> dict:
    path = Path(ray.__file__).parent / "autoscaler" / "ray-schema.json"
    return json.loads(path.read_text())


def test_aws_cluster_config_validates_against_rays_schema(launcher_schema):
    cfg = yaml.safe_load((INFRA / "aws" / "cluster.yaml").read_text())
    jsonschema.validate(cfg, launcher_schema)
    assert cfg["provider"]["type"] == "aws"
    nodes = cfg["available_node_types"]
    assert cfg["head_node_type"] in nodes
    assert nodes[cfg["head_node_type"]]["resources"].get("GPU", 0) == 0
    gpu = [n for n in nodes.values() if n["resources"].get("GPU", 0) >= 1]
    assert gpu and all(n["min_workers"] == 0 < n["max_workers"] <= cfg["max_workers"] for n in gpu)
    for name, node in nodes.items():
        assert node["node_config"]["IamInstanceProfile"]["Name"], f"{name}: S3 via instance profile"
    assert cfg["docker"]["image"].endswith("/" + image_tag())
    # No credentials in the file.
    assert not SECRETISH.search(yaml.safe_dump({k: v for k, v in cfg.items()
                                                if k != "initialization_commands"}))


def test_the_schema_check_catches_a_broken_launcher_config(launcher_schema):
    cfg = yaml.safe_load((INFRA / "aws" / "cluster.yaml").read_text())
    cfg["available_node_types"]["gpu"]["resources"] = {"GPU": "one"}
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(cfg, launcher_schema)
    cfg = yaml.safe_load((INFRA / "aws" / "cluster.yaml").read_text())
    cfg["docker"]["imagee"] = "typo"
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(cfg, launcher_schema)


# ------------------------------------------------------------------------- Kubernetes


def test_every_manifest_parses_and_names_its_kind():
    for folder in (KUBERAY, MLFLOW_K8S):
        found = manifests(folder)
        assert found, folder
        for name, ds in found.items():
            assert ds, name
            for d in ds:
                assert d.get("apiVersion") and d.get("kind"), name
                if d["kind"] != "Kustomization":
                    assert d["metadata"]["name"], name


def test_kuberay_files_are_the_promised_ones():
    kinds = {name: [d["kind"] for d in ds] for name, ds in manifests(KUBERAY).items()}
    assert kinds["raycluster.yaml"] == ["RayCluster"]
    for job in ("train", "tune", "teacher"):
        assert kinds[f"rayjob-{job}.yaml"] == ["RayJob"]


@pytest.mark.parametrize("where, spec", ray_cluster_specs(), ids=lambda x: x if isinstance(x, str) else "")
def test_ray_cluster_spec_has_cpu_head_and_autoscaling_gpu_workers(where, spec):
    assert spec["rayVersion"] == ray.__version__
    assert spec["enableInTreeAutoscaling"] is True
    head = spec["headGroupSpec"]
    assert isinstance(head["rayStartParams"], dict)
    head_res = head["template"]["spec"]["containers"][0]["resources"]
    assert "nvidia.com/gpu" not in head_res.get("limits", {})
    assert head["rayStartParams"]["dashboard-host"] == "0.0.0.0"
    gpu_groups = [g for g in spec["workerGroupSpecs"]
                  if "nvidia.com/gpu" in g["template"]["spec"]["containers"][0]["resources"]["limits"]]
    assert gpu_groups, f"{where}: no GPU worker group"
    for g in spec["workerGroupSpecs"]:
        assert g["groupName"] and isinstance(g["rayStartParams"], dict)
        assert 0 <= g["minReplicas"] <= g["replicas"] <= g["maxReplicas"]
    assert any(g["maxReplicas"] > g["minReplicas"] for g in gpu_groups)  # it can scale
    for t in pod_templates(spec):
        for c in t["spec"]["containers"]:
            assert c["image"] == image_tag(), f"{where}: {c['image']}"


@pytest.mark.parametrize("job", ["train", "tune", "teacher"])
def test_rayjob_shuts_down_and_runs_a_valid_job(job):
    from pipeline.cluster import kinds

    (d,) = docs(KUBERAY / f"rayjob-{job}.yaml")
    assert d["apiVersion"] == "ray.io/v1"
    spec = d["spec"]
    assert spec["shutdownAfterJobFinishes"] is True
    assert spec["ttlSecondsAfterFinished"] >= 0
    argv = shlex.split(spec["entrypoint"])
    assert argv[:2] == ["python", kinds.get(job).entry] and argv[2] == "--config"
    assert (REPO / argv[1]).is_file(), argv[1]
    for c in spec["submitterPodTemplate"]["spec"]["containers"]:
        assert c["image"] == image_tag()
    config, overrides = REPO / argv[3], argv[4:]
    # The entrypoint's config (baked into the image from jobs/configs/) and its overrides
    # validate with the kind's loader; a config file not written yet leaves the overrides
    # checked on the defaults.
    cfg = kinds.get(job).load(config if config.exists() else None, overrides)
    remote = {"train": [cfg.data.windows_url, cfg.train.storage_path] if job == "train" else [],
              "teacher": [cfg.windows_url, cfg.out_url] if job == "teacher" else [],
              "tune": [cfg.storage_path] if job == "tune" else []}[job]
    assert remote and all(url.startswith("s3://") for url in remote), remote


def test_train_rayjob_trains_on_gpus_with_s3_storage():
    from pipeline.config import load_job_config

    (d,) = docs(KUBERAY / "rayjob-train.yaml")
    argv = shlex.split(d["spec"]["entrypoint"])
    cfg = load_job_config(REPO / argv[3], argv[4:])
    assert cfg.train.use_gpu and cfg.train.num_workers >= 1
    assert cfg.train.storage_path.startswith("s3://") and cfg.data.windows_url.startswith("s3://")
    assert cfg.tracking.tracking_uri.startswith("http://mlflow.")
    gpus = sum(g["maxReplicas"] for g in d["spec"]["rayClusterSpec"]["workerGroupSpecs"]
               if "nvidia.com/gpu" in g["template"]["spec"]["containers"][0]["resources"]["limits"])
    assert gpus >= cfg.train.num_workers  # the autoscaler can place every worker


def _pod(template: dict, name: str) -> dict:
    return {"apiVersion": "v1", "kind": "Pod", "metadata": {"name": name, **template.get("metadata", {})},
            "spec": template["spec"]}


def standard_resources() -> list[tuple[str, dict]]:
    """Core-kind documents, plus the pod templates inside the KubeRay custom resources."""
    out = []
    for folder in (KUBERAY, MLFLOW_K8S):
        for name, ds in manifests(folder).items():
            for d in ds:
                if d["apiVersion"].startswith("ray.io/"):
                    spec = d["spec"].get("rayClusterSpec", d["spec"])
                    for i, t in enumerate(pod_templates(spec)):
                        out.append((f"{name}:pod{i}", _pod(t, f"t{i}")))
                    if "submitterPodTemplate" in d["spec"]:
                        out.append((f"{name}:submitter", _pod(d["spec"]["submitterPodTemplate"], "s")))
                elif d["kind"] != "Kustomization":
                    out.append((f"{name}:{d['kind']}", d))
    return out


@pytest.mark.parametrize("where, resource", standard_resources(), ids=lambda x: x if isinstance(x, str) else "")
def test_standard_kinds_validate_against_the_kubernetes_schema(where, resource):
    import kubernetes_validate as kv  # a dev requirement: a broken install fails here
    kv.validate(resource, kv.latest_version(), strict=True)


def test_kubernetes_validation_catches_a_wrong_field():
    import kubernetes_validate as kv  # a dev requirement: a broken install fails here
    (d,) = docs(KUBERAY / "raycluster.yaml")
    pod = _pod(d["spec"]["headGroupSpec"]["template"], "x")
    pod["spec"]["containers"][0]["resources"]["limitz"] = {}
    with pytest.raises(kv.ValidationError):
        kv.validate(pod, kv.latest_version(), strict=True)


def _env_entries(resource: dict):
    def walk(node):
        if isinstance(node, dict):
            if "containers" in node and isinstance(node["containers"], list):
                for c in node["containers"]:
                    yield from c.get("env", []) or []
            for v in node.values():
                yield from walk(v)
        elif isinstance(node, list):
            for v in node:
                yield from walk(v)

    yield from walk(resource)


def test_no_inline_secret_values_outside_example_files():
    for folder in (KUBERAY, MLFLOW_K8S):
        for name, ds in manifests(folder).items():
            for d in ds:
                if d["kind"] == "Secret":
                    assert name.endswith(".example.yaml"), f"{name}: a Secret with values"
                    assert set(d["stringData"].values()) == {"REPLACE_ME"}, name
                    continue
                for e in _env_entries(d):
                    if SECRETISH.search(e["name"]):
                        assert "value" not in e and "secretKeyRef" in e["valueFrom"], (name, e)


# ------------------------------------------------------------------------- docker-compose


COMPOSE_SERVICES = {"minio", "minio-init", "postgres", "mlflow", "ray-head"}


def test_compose_file_names_the_promised_services():
    compose = yaml.safe_load((INFRA / "mlflow" / "docker-compose.yml").read_text())
    assert set(compose["services"]) == COMPOSE_SERVICES
    readme = (INFRA / "README.md").read_text()
    for service in COMPOSE_SERVICES:
        assert f"`{service}`" in readme, f"infra/README.md does not describe {service}"
    ray_head = compose["services"]["ray-head"]
    assert ray_head["build"]["dockerfile"] == "infra/docker/Dockerfile"
    assert ray_head["image"] == image_tag() + "-cpu"
    assert "--dashboard-host=0.0.0.0" in ray_head["command"]
    mlflow = compose["services"]["mlflow"]
    assert mlflow["environment"]["MLFLOW_ARTIFACTS_DESTINATION"].startswith("s3://")
    assert (INFRA / "mlflow" / mlflow["build"]["dockerfile"]).exists()
    for svc in compose["services"].values():
        for port in svc.get("ports", []):
            assert port.startswith("127.0.0.1:"), f"{port}: published on loopback only"
        for key, value in (svc.get("environment") or {}).items():
            if SECRETISH.search(key) or key in ("MINIO_ROOT_USER", "AWS_ACCESS_KEY_ID"):
                assert re.fullmatch(r"\$\{[A-Z_]+(:\?[^}]*|:-[a-z-]*)?\}", str(value)), (key, value)


def test_env_example_holds_placeholders_only():
    for line in (INFRA / "mlflow" / ".env.example").read_text().splitlines():
        if line and not line.startswith("#"):
            key, value = line.split("=", 1)
            if SECRETISH.search(key) or key == "MINIO_ROOT_USER":
                assert value.startswith("REPLACE_ME"), key


def test_mlflow_server_runs_basic_auth_on_postgres_and_s3():
    text = (INFRA / "mlflow" / "entrypoint.py").read_text()
    assert '"--app-name", "basic-auth"' in text and "postgresql://" in text
    (deploy,) = [d for d in docs(MLFLOW_K8S / "mlflow.yaml") if d["kind"] == "Deployment"]
    env = {e["name"]: e for e in deploy["spec"]["template"]["spec"]["containers"][0]["env"]}
    assert env["MLFLOW_ARTIFACTS_DESTINATION"]["value"].startswith("s3://")
    for secret in ("POSTGRES_PASSWORD", "MLFLOW_AUTH_ADMIN_PASSWORD", "MLFLOW_FLASK_SERVER_SECRET_KEY"):
        assert "secretKeyRef" in env[secret]["valueFrom"]


def test_the_mlflow_image_installs_exactly_the_server_extra_the_tests_run():
    """infra/mlflow/Dockerfile's pip line and pyproject's `server` extra (which `make test`
    installs for the PostgreSQL/basic-auth tests) name the same pinned requirements."""
    import tomllib

    extra = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["optional-dependencies"]["server"]
    dockerfile = (INFRA / "mlflow" / "Dockerfile").read_text().replace("\\\n", " ")
    (line,) = [ln for ln in dockerfile.splitlines() if ln.startswith("RUN pip install")]
    words = shlex.split(line.split("&&")[0])
    assert sorted(w for w in words if "==" in w) == sorted(extra)
    assert all("==" in requirement for requirement in extra)
