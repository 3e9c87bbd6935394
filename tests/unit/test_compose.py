"""docker/compose*.yaml: every service's command is a real ``pdmp`` command (parsed by the real CLI
parser with the service's environment), every pdmp service connects in client mode to the router's
endpoint, and the CUDA variant reserves a GPU for the sampler. No docker engine needed."""

from __future__ import annotations

import os
import re
from pathlib import Path

import pytest
import yaml
from pdmp_services.cli import build_parser
from pdmp_services.common import zenoh_config

DOCKER = Path(__file__).resolve().parents[2] / "docker"
PDMP_SERVICES = {"sensor", "map-trainer", "sampler", "planner-1", "planner-2"}


def _load(name: str) -> dict:
    return yaml.safe_load((DOCKER / name).read_text())


def _expand(v: str) -> str:
    """Compose's ``${VAR:-default}`` with nothing set."""
    return re.sub(r"\$\{[A-Za-z_]+:-([^}]*)\}", r"\1", str(v))


def _merged(*files: str) -> dict:
    services: dict = {}
    for f in files:
        for name, svc in _load(f)["services"].items():
            services.setdefault(name, {}).update(svc)
    return services


def _parse(svc: dict, monkeypatch) -> object:
    for k in list(os.environ):
        if k.startswith("PDMP_"):
            monkeypatch.delenv(k)
    for k, v in (svc.get("environment") or {}).items():
        monkeypatch.setenv(k, _expand(v))
    args = build_parser().parse_args([str(c) for c in svc["command"]])  # SystemExit on an unknown command
    assert callable(getattr(args, "func", None))
    return args


def test_compose_has_router_and_all_services():
    services = _load("compose.yaml")["services"]
    assert set(services) == PDMP_SERVICES | {"router"}
    r = services["router"]
    assert r["image"].startswith("eclipse/zenoh:")
    assert "7447:7447" in [str(p) for p in r["ports"]]
    assert any("7447" in str(c) for c in r["command"])


@pytest.mark.parametrize("files", [("compose.yaml",), ("compose.yaml", "compose.cuda.yaml")])
def test_every_command_parses_and_endpoints_agree(files, monkeypatch):
    services = _merged(*files)
    router_cmd = [str(c) for c in services["router"]["command"]]
    listen = router_cmd[router_cmd.index("--listen") + 1]
    router_port = int(listen.rsplit(":", 1)[1])
    namespaces = set()
    for name in PDMP_SERVICES:
        svc = services[name]
        assert "router" in svc.get("depends_on", []), name
        args = _parse(svc, monkeypatch)
        expected = "planner" if name.startswith("planner") else name
        assert args.command == "serve" and args.service == expected, name
        assert args.mode == "client", name
        assert args.no_multicast_scouting, name
        connect = svc["environment"]["PDMP_ZENOH_CONNECT"].split(",")
        for ep in connect:
            proto, host, port = re.fullmatch(r"(tcp|tls|udp|quic)/([^:]+):(\d+)", ep).groups()
            assert host == "router" and int(port) == router_port, (name, ep)
        zenoh_config(args)  # the flags make a valid zenoh configuration
        namespaces.add(args.namespace)
    assert namespaces == {"default"}


def test_every_service_has_a_healthcheck_asking_for_its_own_stats(monkeypatch):
    """``pdmp request stats --service S [--instance I]``, parsed by the real CLI with the service's
    environment: its own service (and, for a planner, its own instance), over the router."""
    services = _load("compose.yaml")["services"]
    for name in PDMP_SERVICES:
        svc = services[name]
        hc = svc["healthcheck"]
        assert hc["test"][0] == "CMD" and hc["test"][1] == "pdmp", name
        args = _parse(dict(svc, command=hc["test"][2:]), monkeypatch)
        assert (args.command, args.request) == ("request", "stats"), name
        expected = "planner" if name.startswith("planner") else name
        assert args.service == expected and args.mode == "client", name
        if expected == "planner":
            assert args.instance == svc["environment"]["PDMP_INSTANCE"] == name
        # the check listens for a few stats periods and ends well within its timeout
        period = float(svc["environment"]["PDMP_STATS_PERIOD"])
        timeout = float(str(hc["timeout"]).rstrip("s"))
        assert 2 * period <= args.wait and args.wait + args.connect_timeout < timeout, name
        zenoh_config(args)


def test_cuda_variant_reserves_a_gpu_for_the_sampler(monkeypatch):
    cuda = _load("compose.cuda.yaml")["services"]
    devices = cuda["sampler"]["deploy"]["resources"]["reservations"]["devices"]
    assert any(d.get("driver") == "nvidia" and "gpu" in d.get("capabilities", []) for d in devices)
    assert "Dockerfile.cuda" in cuda["sampler"]["build"]["dockerfile"]
    args = _parse(_merged("compose.yaml", "compose.cuda.yaml")["sampler"], monkeypatch)
    assert args.device in ("cuda", "auto")


def test_dockerfiles_install_the_package_and_run_pdmp():
    for f in ("Dockerfile.cpu", "Dockerfile.cuda"):
        text = (DOCKER / f).read_text()
        assert "pip install ." in text and 'ENTRYPOINT ["pdmp"]' in text
        for src in ("pyproject.toml", "shared/pdmp", "services"):
            assert f"COPY {src}" in text or "COPY pyproject.toml" in text
        cmd = re.search(r'^CMD (\[.*\])$', text, re.M).group(1)
        argv = yaml.safe_load(cmd)
        assert callable(build_parser().parse_args(argv).func)
    compose = _load("compose.yaml")
    for name in PDMP_SERVICES:
        assert compose["services"][name]["build"]["dockerfile"] == "docker/Dockerfile.cpu"
