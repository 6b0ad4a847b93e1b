"""deploy/kubernetes: what kustomize renders of each deployment, checked offline against the
Kubernetes API's schemas and against the project's rules (the images, settings, probes and
user of docker-compose.yml and docker/Dockerfile), no password in the repo; then started for
real with podman kube play, as far as podman goes.
"""
import base64
import copy
import json
import os
import re
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import kubernetes_validate
import pytest
import yaml

from conftest import ROOT, wait_for

KUBECTL = shutil.which("kubectl")
DEPLOY = ROOT / "deploy" / "kubernetes"
# What kubectl apply -k takes, under deploy/kubernetes. Podman kube play runs no DaemonSets:
# node-routers is rendered and checked here, not started.
DEPLOYMENTS = {"cpu": ".", "gpu": "gpu", "nodes": "node-routers"}
# The oldest Kubernetes minor still maintained upstream and the newest the schemas know.
KUBERNETES_VERSIONS = ("1.35.0", "1.37.0")
WORKLOADS = ("Deployment", "StatefulSet", "DaemonSet")
VERSION = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]
# How each deployment tags each image: the project's version, the CUDA learner's "-cuda".
TAGS = {"cpu": {}, "gpu": {"learner": f"{VERSION}-cuda"}, "nodes": {}}
# The compose service each workload is, where the names differ: a node's router is compose's
# host-router, probed as the run's router is (on the node's network, a check of connections
# to 7447 would count every pod's there).
SERVICE = {"node-router": "host-router"}
PROBED_AS = {"node-router": "router"}
ENDPOINTS = ("DINO_ROUTER", "DINO_LISTEN", "DINO_CONNECT")
CREDENTIAL = re.compile(r"\b(?:users|learner|replay|actor(?:\.[\w.-]+)?):[\w-]{16,}")

needs_kubectl = pytest.mark.skipif(KUBECTL is None, reason="kubectl (for kubectl kustomize) is not installed")


def with_credentials(dest: Path) -> Path:
    """deploy/kubernetes copied to ``dest`` with credentials of its own, made as the README
    says (the repo's copy has none)."""
    shutil.copytree(DEPLOY, dest, ignore=shutil.ignore_patterns("secrets"))
    out = subprocess.run([sys.executable, "-m", "cli", "secrets", "--dir", str(dest / "secrets"),
                          "--host", "nodes", "--kustomize"], cwd=ROOT, capture_output=True, text=True, timeout=60)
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
        path = source["fieldRef"]["fieldPath"]
        if path == "metadata.name":  # the pod's own name, as the path names it
            return path
        assert path == "metadata.labels['apps.kubernetes.io/pod-index']"
        return "0"
    return env["value"]


def _secret_names(volume: dict) -> list[str]:
    """The Secrets a volume holds files of: its own, or its projected sources'."""
    if "secret" in volume:
        return [volume["secret"]["secretName"]]
    return [source["secret"]["name"] for source in volume["projected"]["sources"]]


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
            ("Secret", "dino-router"), ("Service", "router"), ("StatefulSet", "replay"),
            *([("DaemonSet", "node-router"), ("Secret", "dino-host-actor"), ("Secret", "dino-host-router"),
               ("Secret", "dino-host-users")] if name == "nodes" else [])]), name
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
            service = SERVICE.get(name, name)
            pod = workload["spec"]["template"]["spec"]
            (container,) = pod["containers"]
            assert container["name"] == name and service in compose, where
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
            assert image == _default(compose[service]["image"]).rpartition(":")[0], where
            assert tag == TAGS[deployment].get(name, VERSION), f"{where}: {container['image']}"

            check = compose[PROBED_AS.get(name, service)]["healthcheck"]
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
            wanted = _compose_env(service)
            if pod.get("hostNetwork"):  # the node's network: its own endpoints, its pods' ids
                wanted = {k: None if k in ENDPOINTS else v for k, v in wanted.items()}
                if "DINO_ID" in env:
                    assert env["DINO_ID"] == "metadata.name", f"{where}: the pod's name is its id"
                    wanted["DINO_ID"] = None
            assert set(env) <= set(wanted), f"{where}: not compose's {set(env) - set(wanted)}"
            given = {**settings, **env}
            for var, value in wanted.items():
                if value is not None:
                    assert given.get(var) == value, f"{where}: {var}={given.get(var)}, compose {value}"

            volumes = {v["name"]: v for v in pod["volumes"]}
            mounts = {m["mountPath"]: m["name"] for m in container["volumeMounts"]}
            credentials = {s.rsplit("-", 1)[0] for s in _secret_names(volumes[mounts["/run/secrets"]])}
            assert credentials & {f"dino-{service}", f"dino-host-{service}"}, f"{where}: {credentials}"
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


@needs_kubectl
def test_the_actors_of_a_node_use_its_router(rendered):
    """node-routers: a router per node on the node's loopback, linked to the router Service;
    the actors on the node's network connect to it; the run's router knows its host's users.
    (Podman kube play runs no DaemonSets, so this overlay is checked rendered only.)"""
    workloads = _workloads(rendered["nodes"])
    daemon = workloads["node-router"]
    assert daemon["kind"] == "DaemonSet"
    node = daemon["spec"]["template"]["spec"]
    (router,) = node["containers"]
    env = {e["name"]: e["value"] for e in router["env"]}
    assert env["DINO_LISTEN"] == "tcp/127.0.0.1:7447"
    service = next(o for o in rendered["nodes"] if o["kind"] == "Service")
    assert env["DINO_CONNECT"] == f"tcp/{service['metadata']['name']}:{service['spec']['ports'][0]['port']}"
    central = workloads["router"]["spec"]["template"]["spec"]
    for field in ("securityContext", "automountServiceAccountToken"):
        assert node[field] == central[field], field
    for field in ("image", "securityContext", "resources", "readinessProbe", "livenessProbe"):
        assert router[field] == central["containers"][0][field], field
    files = {s["secret"]["name"].rsplit("-", 1)[0]: s["secret"]["items"]
             for s in node["volumes"][0]["projected"]["sources"]}
    assert files == {"dino-host-users": [{"key": "users", "path": "host_users"}],
                     "dino-host-router": [{"key": "router", "path": "host_router"}]}
    assert (env["DINO_USERS"], env["DINO_CREDENTIALS"]) == ("/run/secrets/host_users", "/run/secrets/host_router")
    # The run's router reads hosts/nodes/users beside its users file (proto.access.host_users).
    sources = central["volumes"][0]["projected"]["sources"]
    assert {"key": "users", "path": "hosts/nodes/users"} in sources[1]["secret"]["items"]

    actors = workloads["actor"]["spec"]["template"]["spec"]
    assert node["hostNetwork"] and actors["hostNetwork"]
    assert node["dnsPolicy"] == actors["dnsPolicy"] == "ClusterFirstWithHostNet"
    (actor,) = actors["containers"]
    actor_env = {e["name"]: e.get("value") or e["valueFrom"]["fieldRef"]["fieldPath"] for e in actor["env"]}
    assert actor_env["DINO_ROUTER"] == env["DINO_LISTEN"]
    assert actor_env["DINO_ID"] == "metadata.name"  # the node's hostname is every actor's there
    assert actors["volumes"][0]["secret"]["secretName"].startswith("dino-host-actor-")
    # Nothing else is on the node's network, nor changed but the router's credentials.
    others = {n: w for n, w in workloads.items() if n not in ("node-router", "actor")}
    assert not any(w["spec"]["template"]["spec"].get("hostNetwork") for w in others.values())
    cpu = _workloads(rendered["cpu"])
    assert {n: w for n, w in others.items() if n != "router"} == {
        n: w for n, w in cpu.items() if n not in ("router", "actor")}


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
                 for f in ("users", "learner", "replay", "actor", "router.nodes")]
    for name, objects in rendered.items():
        for obj in objects:
            text = yaml.safe_dump(obj)
            if obj["kind"] == "Secret":
                text = "\n".join(base64.b64decode(v).decode() for v in obj["data"].values())
                assert any(p in text for p in passwords), name
            else:
                assert not any(p in text for p in passwords), f"{name}: {obj['kind']}"


# --- Started for real: podman kube play (podman 4.3) ------------------------------------------
# What podman cannot run, and what the test does in its place:
# - Services: podman has none. The router's pod joins the test's network under the alias
#   router, the name the router's Service gives it in a cluster, so tcp/router:7447 reaches it.
# - StatefulSets: podman plays Pods and Deployments only. Each replica is played as the Pod
#   its controller would make (replay-0, the pod-index label), on a claim named as the
#   controller names it (runs-replay-0).
# - The controllers themselves: nothing replaces a pod that is gone. The test deletes an
#   actor's pod and plays the Deployment's template again as a pod of a new name, as its
#   ReplicaSet would; a pod stopped and started again on its claim stands for a rescheduled one.
# - Secret volumes: podman 4.3 writes their files still base64-encoded (and fails on a volume
#   without `optional`). Each Secret is handed to its pod as a ConfigMap of the same name,
#   files and mount, its data decoded.
# - emptyDir of medium Memory: podman 4.3 makes any emptyDir a volume on disk. Its pods have
#   a tmpfs /dev/shm of their own, which the test leaves them (and checks).
# - Readiness probes, fsGroup, seccompProfile and the API token setting are not acted on; a
#   liveness probe becomes the container's healthcheck, which the test runs.
THROUGHPUT = re.compile(r"env ([\d.]+) steps/s \((\d+) total\).*?updates [\d.]+/s \((\d+),.*\| actors (\d+)")
FAST = {"DINO_LOG_INTERVAL_S": "3", "DINO_MIN_SIZE": "300"}  # rows every 3 s, training soon


def _podman(*args, check=True, timeout=300) -> subprocess.CompletedProcess:
    out = subprocess.run(["podman", *map(str, args)], cwd=ROOT, text=True, timeout=timeout,
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    if check and out.returncode != 0:
        pytest.fail(f"podman {' '.join(map(str, args))} exited with {out.returncode}:\n{out.stdout[-4000:]}")
    return out


def _images(objects: list[dict]) -> dict[str, str]:
    """The image each Dockerfile target is tagged with in the manifests."""
    return {c["name"]: c["image"] for w in _workloads(objects).values()
            for c in w["spec"]["template"]["spec"]["containers"]}


def _build(images: dict[str, str]) -> None:
    """docker/Dockerfile's targets under the manifests' tags, as the compose test builds them:
    from the build cache where it has them, else with this machine's torch wheel."""
    def build_all() -> bool:
        return all(_podman("build", "-q", "-f", "docker/Dockerfile", "--target", target,
                           "--build-arg", "TORCH_INDEX=", "-t", image, ".", check=False,
                           timeout=1500).returncode == 0 for target, image in images.items())
    subprocess.run(["bash", "docker/local-context.sh"], cwd=ROOT, check=True)
    if not build_all():
        subprocess.run(["bash", "docker/local-context.sh", "--wheel"], cwd=ROOT, check=True)
        try:
            assert build_all(), "the images do not build"
        finally:
            subprocess.run(["bash", "docker/local-context.sh", "--no-wheel"], cwd=ROOT, check=True)


def _as_pods(objects: list[dict]) -> dict[str, list[dict]]:
    """Per service, what podman kube play is given in place of its workload: the settings,
    its credentials as a ConfigMap, its claims and its Deployment or Pods."""
    objects = copy.deepcopy(objects)
    settings = next(o for o in objects if o["kind"] == "ConfigMap")
    secrets = {o["metadata"]["name"]: o for o in objects if o["kind"] == "Secret"}
    claims = {o["metadata"]["name"]: o for o in objects if o["kind"] == "PersistentVolumeClaim"}
    played = {}
    for name, workload in _workloads(objects).items():
        spec = workload["spec"]["template"]["spec"]
        (service,) = (c["name"] for c in spec["containers"])
        volumes = {v["name"]: v for v in spec["volumes"]}
        docs = [settings]
        for volume in list(volumes.values()):
            if "secret" in volume:
                secret = secrets[volume.pop("secret")["secretName"]]
                volume["configMap"] = {"name": secret["metadata"]["name"]}
                docs.append({"apiVersion": "v1", "kind": "ConfigMap", "metadata": secret["metadata"],
                             "data": {k: base64.b64decode(v).decode() for k, v in secret["data"].items()}})
            elif volume.get("emptyDir", {}).get("medium") == "Memory":
                del volumes[volume["name"]]
                for c in spec["containers"]:
                    c["volumeMounts"] = [m for m in c["volumeMounts"] if m["name"] != volume["name"]]
        spec["volumes"] = list(volumes.values())
        for volume in spec["volumes"]:
            if "persistentVolumeClaim" in volume:
                docs.append(claims[volume["persistentVolumeClaim"]["claimName"]])
        if workload["kind"] == "Deployment":
            docs.append(workload)
        else:  # a StatefulSet's replicas, as its controller makes them
            for ordinal in range(workload["spec"]["replicas"]):
                pod = f"{name}-{ordinal}"
                labels = {**workload["spec"]["template"]["metadata"]["labels"],
                          "apps.kubernetes.io/pod-index": str(ordinal),
                          "statefulset.kubernetes.io/pod-name": pod}
                pod_volumes = list(spec["volumes"])
                for template in workload["spec"]["volumeClaimTemplates"]:
                    claim = f"{template['metadata']['name']}-{pod}"
                    docs.append({"apiVersion": "v1", "kind": "PersistentVolumeClaim",
                                 "metadata": {"name": claim}, "spec": template["spec"]})
                    pod_volumes.append({"name": template["metadata"]["name"],
                                        "persistentVolumeClaim": {"claimName": claim}})
                docs.append({"apiVersion": "v1", "kind": "Pod",
                             "metadata": {"name": pod, "labels": labels},
                             "spec": {**spec, "hostname": pod, "volumes": pod_volumes}})
        played[service] = docs
    return played


def _write(path: Path, docs: list[dict]) -> Path:
    path.write_text(yaml.safe_dump_all(docs))
    return path


@pytest.mark.slow
@needs_kubectl
@pytest.mark.skipif(os.geteuid() != 0, reason="podman, apt and debootstrap need root")
def test_kube_play_trains_scales_replaces_an_actor_and_resumes(tmp_path):
    subprocess.run(["bash", "scripts/setup-containers.sh"], cwd=ROOT, check=True, timeout=900,
                   stdout=subprocess.DEVNULL)
    subprocess.run(["bash", "docker/base-image.sh"], cwd=ROOT, check=True, timeout=600)
    prefix = f"t{os.getpid()}-"
    # The deployment, with faster settings and a name prefix of this test: an overlay of
    # its own, as a user's would be.
    deploy = with_credentials(tmp_path / "kubernetes")
    with (deploy / "base" / "settings.env").open("a") as f:
        f.write("".join(f"{k}={v}\n" for k, v in FAST.items()))
    (tmp_path / "test").mkdir()
    (tmp_path / "test" / "kustomization.yaml").write_text(
        f"resources: [../kubernetes]\nnamePrefix: {prefix}\n")
    objects = render(tmp_path / "test")
    _build(_images(objects))
    actors = next(w for w in _workloads(objects).values() if w["metadata"]["name"] == f"{prefix}actor")
    actors["spec"]["replicas"] = 2  # what kubectl scale deployment/actor --replicas=2 sets
    played = _as_pods(objects)
    files = {name: _write(tmp_path / f"{name}.yaml", docs) for name, docs in played.items()}
    network = f"{prefix}net"
    pods = {"router": f"{prefix}router-pod-0", "replay": f"{prefix}replay-0",
            "learner": f"{prefix}learner-pod-0", "actor": f"{prefix}actor-pod-0"}

    def logs(service: str) -> str:
        return _podman("logs", f"{pods[service]}-{service}").stdout

    def rows() -> list[tuple[float, ...]]:
        """(env steps/s, env steps, updates, actors) of every learner log line."""
        return [tuple(map(float, m.groups())) for m in THROUGHPUT.finditer(logs("learner"))]

    _podman("network", "create", network)
    try:
        _podman("kube", "play", "--network", f"{network}:alias=router", files["router"])
        for service in ("replay", "learner", "actor"):
            _podman("kube", "play", "--network", network, files[service])
        running = _podman("ps", "--filter", f"name=^{prefix}", "--format", "{{.Names}}").stdout.split()
        containers = [c for c in running if not c.endswith("-infra")]
        assert len(containers) == 5, running  # router, replay, learner, 2 actors

        trained = wait_for(lambda: [r for r in rows() if r[2] > 0 and r[3] == 2], timeout_s=300, every_s=3)
        assert trained, f"no updates with 2 actors:\n{logs('learner')[-3000:]}"
        metrics = Path(_podman("volume", "inspect", "--format", "{{.Mountpoint}}",
                               f"{prefix}learner-runs").stdout.strip()) / "dino" / "metrics.jsonl"

        # As the manifests say: the images' user, the limits, the probes, /dev/shm in memory.
        for ctr in containers:
            assert _podman("exec", ctr, "id", "-u").stdout.split() == ["10001"], ctr
            healthy = wait_for(lambda: _podman("healthcheck", "run", ctr, check=False).returncode == 0,
                               timeout_s=60, every_s=3)
            assert healthy, f"{ctr}: its liveness probe fails"
        limits = {c["name"]: c["resources"]["limits"]["memory"] for w in _workloads(objects).values()
                  for c in w["spec"]["template"]["spec"]["containers"]}
        assert _podman("inspect", "--format", "{{.HostConfig.Memory}}", f"{pods['learner']}-learner"
                       ).stdout.strip() == str(int(limits["learner"][:-2]) << 30)
        assert _podman("exec", f"{pods['actor']}-actor", "stat", "-f", "-c", "%T", "/dev/shm"
                       ).stdout.strip() == "tmpfs"
        print(_podman("stats", "--no-stream", "--format", "{{.Name}} {{.MemUsage}} {{.CPUPerc}}",
                      *containers).stdout)

        # An actor's pod is deleted; its ReplicaSet would make a new one of the Deployment's
        # template, with a new name: a new actor id, which joins the run.
        _podman("pod", "rm", "-f", "-t", "0", pods["actor"])
        new_actor = f"{prefix}actor-replaced"
        template = actors["spec"]["template"]
        replacement = [d for d in played["actor"] if d["kind"] != "Deployment"] + [
            {"apiVersion": "v1", "kind": "Pod", "metadata": {**template["metadata"], "name": new_actor},
             "spec": next(d for d in played["actor"] if d["kind"] == "Deployment")["spec"]["template"]["spec"]}]
        before = json.loads(metrics.read_text().splitlines()[-1])
        _podman("kube", "play", "--network", network, _write(tmp_path / "replacement.yaml", replacement))

        def rejoined():
            row = json.loads(metrics.read_text().splitlines()[-1])
            return row if (new_actor in row["actor_policy_versions"] and row["actors_alive"] == 2
                           and row["transitions"] > before["transitions"] + 300
                           and row["updates"] > before["updates"]) else None
        assert wait_for(rejoined, timeout_s=180, every_s=2), metrics.read_text().splitlines()[-1]

        # The replay's and the learner's pods stopped and started on their claims, as when
        # rescheduled: each goes on from its snapshot or checkpoint.
        for service, grace in (("replay", 60), ("learner", 15)):
            _podman("pod", "stop", "-t", grace, pods[service])
            _podman("pod", "start", pods[service])
        resumed = wait_for(lambda: re.search(r"replay resumed (\d+) transitions", logs("replay")),
                           timeout_s=180, every_s=2)
        assert resumed and int(resumed[1]) > 0, logs("replay")[-2000:]
        back = wait_for(lambda: re.search(r"learner resumed: .*?updates (\d+)", logs("learner")),
                        timeout_s=180, every_s=2)
        assert back and int(back[1]) >= before["updates"], logs("learner")[-2000:]
        steps = len(rows())
        assert wait_for(lambda: len(rows()) > steps + 2 and rows()[-1][2] > int(back[1]), timeout_s=120,
                        every_s=3), f"no training after the restart:\n{logs('learner')[-2000:]}"
    finally:
        left = _podman("pod", "ps", "-q", "--filter", f"name=^{prefix}", check=False).stdout.split()
        if left:
            _podman("pod", "rm", "-f", "-t", "5", *left, check=False)
        volumes = _podman("volume", "ls", "-q", "--filter", f"name={prefix}", check=False).stdout.split()
        if volumes:
            _podman("volume", "rm", "-f", *volumes, check=False)
        _podman("network", "rm", "-f", network, check=False)
