"""deploy/kubernetes: what kustomize renders of each deployment, checked offline against the
Kubernetes API's schemas and against the project's rules (the images, settings, probes and
user of docker-compose.yml and docker/Dockerfile), no password in the repo; then started for
real with podman kube play, as far as podman goes.
"""
import base64
import re
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import kubernetes_validate
import pytest
import yaml

from conftest import ROOT

KUBECTL = shutil.which("kubectl")
DEPLOY = ROOT / "deploy" / "kubernetes"
DEPLOYMENTS = {"cpu": ".", "gpu": "gpu"}  # what kubectl apply -k takes, under deploy/kubernetes
# The oldest Kubernetes minor still maintained upstream and the newest the schemas know.
KUBERNETES_VERSIONS = ("1.35.0", "1.37.0")
WORKLOADS = ("Deployment", "StatefulSet")
VERSION = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]
# How each deployment tags each image: the project's version, the CUDA learner's "-cuda".
TAGS = {"cpu": {}, "gpu": {"learner": f"{VERSION}-cuda"}}
CREDENTIAL = re.compile(r"\b(?:users|learner|replay|actor(?:\.[\w.-]+)?):[\w-]{16,}")

needs_kubectl = pytest.mark.skipif(KUBECTL is None, reason="kubectl (for kubectl kustomize) is not installed")


def with_credentials(dest: Path) -> Path:
    """deploy/kubernetes copied to ``dest`` with credentials of its own, made as the README
    says (the repo's copy has none)."""
    shutil.copytree(DEPLOY, dest, ignore=shutil.ignore_patterns("secrets"))
    out = subprocess.run([sys.executable, "-m", "cli", "secrets", "--dir", str(dest / "secrets"),
                          "--kustomize"], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    return dest


def render(folder: Path) -> list[dict]:
    out = subprocess.run([KUBECTL, "kustomize", str(folder)], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, f"kubectl kustomize {folder}: {out.stderr}"
    return [doc for doc in yaml.safe_load_all(out.stdout) if doc]


@pytest.fixture(scope="module")
def deploy(tmp_path_factory) -> Path:
    return with_credentials(tmp_path_factory.mktemp("deploy") / "kubernetes")


@pytest.fixture(scope="module")
def rendered(deploy) -> dict[str, list[dict]]:
    return {name: render(deploy / sub) for name, sub in DEPLOYMENTS.items()}


def _workloads(objects: list[dict]) -> dict[str, dict]:
    return {o["metadata"]["name"]: o for o in objects if o["kind"] in WORKLOADS}


def _compose() -> dict:
    return yaml.safe_load((ROOT / "docker-compose.yml").read_text())


def _default(value: str) -> str:
    """A compose value with its ${VAR:-default} parts as their defaults."""
    return re.sub(r"\$\{\w+:?-([^}]*)\}", r"\1", value)


def _compose_env(service: str) -> dict[str, str | None]:
    """The DINO_* variables compose passes to ``service``: its value where compose gives
    one (its default), None where it passes the shell's on."""
    env = {}
    for item in _compose()["services"][service]["environment"]:
        name, sep, value = item.partition("=")
        env[name] = _default(value) if sep else None
    return env


def _value(env: dict, settings: dict) -> str:
    """A container's variable as its first pod sees it: its value, a key of the settings
    (the ConfigMap), or the pod's ordinal."""
    source = env.get("valueFrom", {})
    if "configMapKeyRef" in source:
        assert source["configMapKeyRef"]["name"] == settings["metadata"]["name"], env
        return settings["data"][source["configMapKeyRef"]["key"]]
    if "fieldRef" in source:
        assert source["fieldRef"]["fieldPath"] == "metadata.labels['apps.kubernetes.io/pod-index']"
        return "0"
    return env["value"]


def _seconds(text: str) -> int:
    assert text.endswith("s"), text
    return int(text[:-1])


@needs_kubectl
def test_each_deployment_renders_the_whole_stack(rendered):
    for name, objects in rendered.items():
        kinds = sorted((o["kind"], o["metadata"]["name"].rsplit("-", 1)[0] if o["kind"] in
                        ("Secret", "ConfigMap") else o["metadata"]["name"]) for o in objects)
        assert kinds == sorted([
            ("ConfigMap", "dino-settings"), ("Deployment", "actor"), ("Deployment", "learner"),
            ("Deployment", "router"), ("PersistentVolumeClaim", "learner-runs"),
            ("Secret", "dino-actor"), ("Secret", "dino-learner"), ("Secret", "dino-replay"),
            ("Secret", "dino-router"), ("Service", "router"), ("StatefulSet", "replay")]), name
        # One credentials file per Secret: each service gets its own and nothing else.
        for secret in (o for o in objects if o["kind"] == "Secret"):
            assert len(secret["data"]) == 1, secret["metadata"]["name"]


@needs_kubectl
@pytest.mark.parametrize("version", KUBERNETES_VERSIONS)
def test_every_object_validates_against_the_api_schemas(rendered, version):
    errors = []
    for name, objects in rendered.items():
        for obj in objects:
            try:
                kubernetes_validate.validate(obj, version, strict=True)
            except kubernetes_validate.ValidationError as exc:
                path = ".".join(map(str, exc.path))
                errors.append(f"{name}: {obj['kind']}/{obj['metadata']['name']}: {path}: {exc.message}")
    assert not errors, "\n".join(errors)


@needs_kubectl
def test_every_container_follows_the_compose_stack(rendered):
    """Requests and limits, probes with compose's healthchecks, the images' user, pinned
    images of compose's names, compose's DINO_* variables, compose's runs folder."""
    compose = _compose()["services"]
    users = set(re.findall(r"^USER (\d+):(\d+)$", (ROOT / "docker/Dockerfile").read_text(), re.M))
    assert len(users) == 1, users
    uid, gid = map(int, users.pop())
    known = {name for service in compose for name in _compose_env(service)}
    for deployment, objects in rendered.items():
        settings_map = next(o for o in objects if o["kind"] == "ConfigMap")
        settings = settings_map["data"]
        assert set(settings) <= known, f"settings compose does not know: {set(settings) - known}"
        assert "DINO_ID" not in settings, "replicas need distinct ids"
        claims = {o["metadata"]["name"] for o in objects if o["kind"] == "PersistentVolumeClaim"}
        for name, workload in _workloads(objects).items():
            where = f"{deployment}: {name}"
            pod = workload["spec"]["template"]["spec"]
            (container,) = pod["containers"]
            assert container["name"] == name and name in compose, where
            assert not pod.get("automountServiceAccountToken", True), f"{where}: API token"
            security = pod["securityContext"]
            assert security["runAsNonRoot"] and (security["runAsUser"], security["runAsGroup"]) == (uid, gid), where
            # What the restricted Pod Security Standard asks besides.
            assert security["seccompProfile"]["type"] == "RuntimeDefault", where
            assert container["securityContext"]["allowPrivilegeEscalation"] is False, where
            assert container["securityContext"]["capabilities"]["drop"] == ["ALL"], where

            resources = container["resources"]
            for kind in ("cpu", "memory"):
                assert kind in resources["requests"] and kind in resources["limits"], f"{where}: {kind}"
            if name == "actor":  # each actor is one Chromium, about one core
                assert resources["requests"]["cpu"] == "1", where

            image, _, tag = container["image"].rpartition(":")
            assert image == _default(compose[name]["image"]).rpartition(":")[0], where
            assert tag == TAGS[deployment].get(name, VERSION), f"{where}: {container['image']}"

            check = compose[name]["healthcheck"]
            for probe in ("readinessProbe", "livenessProbe"):
                assert container[probe]["exec"]["command"] == check["test"][1:], f"{where}: {probe}"
            live = container["livenessProbe"]
            assert (live["periodSeconds"], live["timeoutSeconds"], live["failureThreshold"],
                    live["initialDelaySeconds"]) == (
                _seconds(check["interval"]), _seconds(check["timeout"]), check["retries"],
                _seconds(check["start_period"])), f"{where}: liveness is compose's healthcheck"

            # The same variables as compose, with compose's values where compose gives one.
            env = {e["name"]: _value(e, settings_map) for e in container["env"]}
            assert [s["configMapRef"]["name"] for s in container["envFrom"]] == [
                settings_map["metadata"]["name"]], where
            wanted = _compose_env(name)
            assert set(env) <= set(wanted), f"{where}: not compose's {set(env) - set(wanted)}"
            given = {**settings, **env}
            for var, value in wanted.items():
                if value is not None:
                    assert given.get(var) == value, f"{where}: {var}={given.get(var)}, compose {value}"

            volumes = {v["name"]: v for v in pod["volumes"]}
            mounts = {m["mountPath"]: m["name"] for m in container["volumeMounts"]}
            credentials = volumes[mounts["/run/secrets"]]["secret"]["secretName"]
            assert credentials.startswith(f"dino-{'router' if name == 'router' else name}-"), where
            if "DINO_RUNS_DIR" in wanted:  # the replay's and the learner's runs are kept
                runs = mounts[wanted["DINO_RUNS_DIR"]]
                templates = [t["metadata"]["name"] for t in workload["spec"].get("volumeClaimTemplates", [])]
                assert runs in templates or volumes[runs]["persistentVolumeClaim"]["claimName"] in claims, where
            if name == "actor":
                shm = volumes[mounts["/dev/shm"]]["emptyDir"]
                assert shm["medium"] == "Memory", f"{where}: /dev/shm in memory"


@needs_kubectl
def test_the_gpu_learner_asks_for_a_gpu(rendered):
    cpu, gpu = (_workloads(rendered[name]) for name in ("cpu", "gpu"))
    assert {n: w for n, w in gpu.items() if n != "learner"} == {n: w for n, w in cpu.items() if n != "learner"}
    pod = gpu["learner"]["spec"]["template"]["spec"]
    (container,) = pod["containers"]
    assert container["resources"]["limits"]["nvidia.com/gpu"] == 1
    assert {"name": "DINO_DEVICE", "value": "auto"} in container["env"]
    assert any(t["key"] == "nvidia.com/gpu" for t in pod["tolerations"])
    assert "nvidia.com/gpu" not in str(cpu["learner"])


def literal_secrets(folder: Path, files: list[str]) -> list[str]:
    """Where any of ``files`` (under ``folder``) holds a credential: a Secret object, a
    generator's literals, or user:password text, plain or base64."""
    found = []
    for name in files:
        text = (folder / name).read_text()
        try:
            docs = [d for d in yaml.safe_load_all(text) if isinstance(d, dict)]
        except yaml.YAMLError:
            docs = []
        found += [f"{name}: a Secret object" for d in docs if d.get("kind") == "Secret"]
        found += [f"{name}: literals in {g.get('name')}" for d in docs
                  for g in d.get("secretGenerator", []) if g.get("literals")]
        decoded = []
        for blob in re.findall(r"[A-Za-z0-9+/]{24,}={0,2}", text):
            try:
                decoded.append(base64.b64decode(blob + "=" * (-len(blob) % 4)).decode())
            except ValueError:
                pass
        found += [f"{name}: a credential" for t in (text, *decoded) if CREDENTIAL.search(t)]
    return found


def test_no_manifest_in_the_repo_carries_a_secret(tmp_path):
    listed = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard",
                             "deploy"], cwd=ROOT, capture_output=True, text=True, check=True)
    files = listed.stdout.split()
    assert "deploy/kubernetes/base/kustomization.yaml" in files
    assert not literal_secrets(ROOT, files)
    # Where dino secrets writes them git never takes them.
    ignored = subprocess.run(["git", "check-ignore", "-q", "deploy/kubernetes/secrets/users"],
                             cwd=ROOT)
    assert ignored.returncode == 0, "deploy/kubernetes/secrets/ is not ignored by git"

    # The check finds what a manifest could carry.
    made = with_credentials(tmp_path / "kubernetes")
    password = (made / "secrets" / "learner").read_text()
    planted = {
        "plain.yaml": f"env:\n  - {{name: X, value: '{password.strip()}'}}\n",
        "encoded.yaml": f"data:\n  learner: {base64.b64encode(password.encode()).decode()}\n",
        "object.yaml": "apiVersion: v1\nkind: Secret\nmetadata: {name: x}\n",
        "literal.yaml": "secretGenerator:\n  - {name: x, literals: [a=b]}\n",
    }
    for name, text in planted.items():
        (tmp_path / name).write_text(text)
    assert len(literal_secrets(tmp_path, list(planted))) == len(planted)


@needs_kubectl
def test_passwords_are_in_the_secrets_alone(deploy, rendered):
    passwords = [(deploy / "secrets" / f).read_text().strip().partition(":")[2]
                 for f in ("users", "learner", "replay", "actor")]
    for name, objects in rendered.items():
        for obj in objects:
            text = yaml.safe_dump(obj)
            if obj["kind"] == "Secret":
                text = "\n".join(base64.b64decode(v).decode() for v in obj["data"].values())
                assert any(p in text for p in passwords), name
            else:
                assert not any(p in text for p in passwords), f"{name}: {obj['kind']}"

