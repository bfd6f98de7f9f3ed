"""deploy/k8s and deploy/envoy: YAML syntax and the properties the
deployment relies on (nothing here talks to a cluster or to Envoy; no
Kubernetes or Envoy runs on the build machines).

The YAML tests need python3-yaml (skipped without it). BLINDSPOT_SOURCE_DIR names the
repository (ctest sets it; default: two levels up from this file).
"""

import os
import re

import pytest

try:
    import yaml
except ImportError:  # python3-yaml is not installed
    yaml = None

SOURCE = os.environ.get("BLINDSPOT_SOURCE_DIR") or os.path.abspath(
    os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", ".."))
DEPLOY = os.path.join(SOURCE, "deploy")
K8S = os.path.join(DEPLOY, "k8s")


def load(path):
    if yaml is None:
        pytest.skip("python3-yaml is not installed: YAML not checked")
    with open(path) as f:
        return [d for d in yaml.safe_load_all(f) if d is not None]


@pytest.fixture(scope="module")
def objects():
    """{(kind, name): object} of every manifest in deploy/k8s."""
    out = {}
    for name in sorted(os.listdir(K8S)):
        if not name.endswith(".yaml") or name == "kustomization.yaml":
            continue
        for doc in load(os.path.join(K8S, name)):
            key = (doc["kind"], doc["metadata"]["name"])
            assert key not in out, key
            assert doc["metadata"].get("namespace", "blindspot") == \
                "blindspot", key
            out[key] = doc
    return out


def test_every_yaml_parses():
    paths = [os.path.join(K8S, n) for n in os.listdir(K8S)
             if n.endswith(".yaml")]
    paths.append(os.path.join(DEPLOY, "envoy", "envoy.yaml"))
    for path in paths:
        assert load(path), path


def test_kustomization_lists_every_manifest(objects):
    k = load(os.path.join(K8S, "kustomization.yaml"))[0]
    listed = set(k["resources"])
    present = {n for n in os.listdir(K8S)
               if n.endswith(".yaml") and n != "kustomization.yaml"}
    assert listed == present


def test_statefulset(objects):
    sts = objects[("StatefulSet", "blindspot")]
    spec = sts["spec"]
    assert spec["replicas"] == 3
    assert spec["serviceName"] == "blindspot-headless"
    pod = spec["template"]["spec"]
    assert pod["securityContext"]["runAsNonRoot"] is True
    (c,) = pod["containers"]
    for probe in ("readinessProbe", "livenessProbe", "startupProbe"):
        assert c[probe]["grpc"]["port"] == 50051, probe
    r = c["resources"]
    assert r["requests"] == r["limits"] == {"cpu": "2", "memory": "4Gi"}
    args = c["args"]
    assert "--require_routing_header" in args
    assert "--replica_id=$(POD_NAME)" in args
    # One data dir shared by every replica (per-vehicle leases, failover
    # loads a vehicle from it).
    assert "--data_dir=/var/lib/blindspot" in args
    # Enough room for the vehicles at ~50 MB each, plus the process.
    (max_vehicles,) = [int(a.split("=")[1]) for a in args
                       if a.startswith("--max_vehicles=")]
    assert max_vehicles * 50 <= 4096 * 0.8
    # Long enough for the server's 10 s drain and the final save.
    assert pod["terminationGracePeriodSeconds"] >= 20
    (volume,) = pod["volumes"]
    claim = objects[("PersistentVolumeClaim",
                     volume["persistentVolumeClaim"]["claimName"])]
    assert claim["spec"]["accessModes"] == ["ReadWriteMany"]
    labels = spec["selector"]["matchLabels"]
    assert spec["template"]["metadata"]["labels"].items() >= labels.items()


def test_services(objects):
    sts = objects[("StatefulSet", "blindspot")]
    planner = sts["spec"]["selector"]["matchLabels"]
    headless = objects[("Service", "blindspot-headless")]["spec"]
    assert headless["clusterIP"] == "None"
    assert headless["selector"] == planner
    front = objects[("Service", "blindspot")]["spec"]
    assert front["type"] == "ClusterIP"
    haproxy = objects[("Deployment", "blindspot-haproxy")]["spec"]
    assert front["selector"] == haproxy["selector"]["matchLabels"]
    assert [p["port"] for p in front["ports"]] == [50051]


def test_pdb(objects):
    pdb = objects[("PodDisruptionBudget", "blindspot")]["spec"]
    assert pdb["minAvailable"] == 2
    sts = objects[("StatefulSet", "blindspot")]
    assert pdb["selector"]["matchLabels"] == \
        sts["spec"]["selector"]["matchLabels"]


def test_haproxy_deployment_fills_the_cfg_template(objects):
    cm = objects[("ConfigMap", "blindspot-haproxy")]
    with open(os.path.join(DEPLOY, "haproxy", "haproxy.cfg")) as f:
        cfg = f.read()
    # The ConfigMap is the cfg, byte for byte
    # (deploy/k8s/make-haproxy-configmap.sh).
    assert cm["data"]["haproxy.cfg"] == cfg
    wanted = set(re.findall(r"\$\{(BLINDSPOT_[A-Z0-9_]+)\}", cfg))
    assert {"BLINDSPOT_BACKEND_1", "BLINDSPOT_BACKEND_2",
            "BLINDSPOT_BACKEND_3"} <= wanted
    pod = objects[("Deployment", "blindspot-haproxy")]["spec"]["template"][
        "spec"]
    (c,) = pod["containers"]
    env = {e["name"]: e.get("value") for e in c["env"]}
    assert wanted <= set(env), wanted - set(env)
    sts = objects[("StatefulSet", "blindspot")]
    for i in range(sts["spec"]["replicas"]):
        # Server line i+1 names StatefulSet pod i by its FQDN.
        assert env["BLINDSPOT_BACKEND_%d" % (i + 1)] == (
            "blindspot-%d.blindspot-headless.$(POD_NAMESPACE)"
            ".svc.cluster.local:50051" % i)
    (volume,) = pod["volumes"]
    assert volume["configMap"]["name"] == "blindspot-haproxy"


def test_envoy_hashes_on_the_vehicle_header():
    (envoy,) = load(os.path.join(DEPLOY, "envoy", "envoy.yaml"))
    (cluster,) = envoy["static_resources"]["clusters"]
    assert cluster["lb_policy"] == "RING_HASH"
    (check,) = cluster["health_checks"]
    assert "grpc_health_check" in check
    (listener,) = envoy["static_resources"]["listeners"]
    (hcm,) = listener["filter_chains"][0]["filters"]
    assert hcm["typed_config"]["codec_type"] == "HTTP2"
    (vhost,) = hcm["typed_config"]["route_config"]["virtual_hosts"]
    (route,) = vhost["routes"]
    assert route["route"]["cluster"] == cluster["name"]
    assert route["route"]["hash_policy"] == [
        {"header": {"header_name": "x-blindspot-vehicle"}}]
    assert route["route"]["timeout"] == "0s"


def _dockerfile_runtime_packages():
    """The packages the runtime stage of deploy/Dockerfile installs."""
    with open(os.path.join(DEPLOY, "Dockerfile")) as f:
        text = f.read()
    runtime = text[text.index("AS runtime"):]
    install = re.search(r"apt-get install -y --no-install-recommends"
                        r"((?:[^\n]*\\\n)+[^\n]*)", runtime)
    assert install, "no apt-get install in the runtime stage"
    words = install.group(1).replace("\\\n", " ").split("&&")[0].split()
    return [w for w in words if re.match(r"^[a-z0-9][a-z0-9+.-]+$", w)]


def test_dockerfile_runtime_packages_cover_the_binaries():
    """Every shared library of the built server and CLI belongs to a
    package the runtime stage installs, or to one of their dependencies
    (apt-cache, dpkg: the machine's own package database, no download)."""
    import shutil
    import subprocess
    binaries = [os.environ.get(v) for v in ("BLINDSPOT_SERVER",
                                             "BLINDSPOT_CLI")]
    binaries = [b for b in binaries if b]
    if not binaries:
        pytest.skip("BLINDSPOT_SERVER / BLINDSPOT_CLI not set (ctest sets "
                    "them)")
    for tool in ("ldd", "dpkg", "apt-cache"):
        if not shutil.which(tool):
            pytest.skip("%s not available" % tool)
    packages = _dockerfile_runtime_packages()
    assert "libgrpc++1.51" in packages, packages
    closure = subprocess.run(
        ["apt-cache", "depends", "--recurse", "--no-recommends",
         "--no-suggests", "--no-conflicts", "--no-breaks", "--no-replaces",
         "--no-enhances"] + packages,
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        timeout=60)
    assert closure.returncode == 0, closure.stderr
    provided = {line.strip() for line in closure.stdout.splitlines()
                if line and not line.startswith(" ")}
    libs = set()
    for binary in binaries:
        out = subprocess.run(["ldd", binary], stdout=subprocess.PIPE,
                             text=True, timeout=30).stdout
        libs.update(re.findall(r"=> (/\S+)", out))
    assert libs, binaries
    # One dpkg -S for all: a library is named by its path or, on merged-/usr
    # systems, by the path its link resolves to.
    paths = sorted(libs | {os.path.realpath(lib) for lib in libs})
    owned = subprocess.run(["dpkg", "-S"] + paths, stdout=subprocess.PIPE,
                           stderr=subprocess.DEVNULL, text=True, timeout=60)
    owner_of = {}
    for line in owned.stdout.splitlines():
        package, _, path = line.partition(": ")
        owner_of[path.strip()] = package.split(":")[0]
    missing = {}
    for lib in sorted(libs):
        owner = owner_of.get(lib) or owner_of.get(os.path.realpath(lib))
        if owner is None:
            missing[lib] = "(no Debian package owns it)"
        elif owner not in provided:
            missing[lib] = owner
    assert not missing, (
        "add these packages to deploy/Dockerfile's runtime stage: %r" %
        missing)
