"""``i2s-flight foresight serve`` and the Zenoh TLS settings it takes: serves a backend by
name, over TLS too, stops cleanly on SIGTERM, and refuses bad input in one line.

Split from ``test_service.py`` (files under 500 lines). Zenoh TCP ports 17600-17629 (shared
with that file's range).
"""

import json
import shutil
import subprocess
from pathlib import Path

import cv2
import numpy as np
import pytest

from i2s_flight.foresight import (
    Observation,
)
from i2s_flight.foresight.remote import RemoteForesight, zenoh_settings
from i2s_flight.link.config import ZenohSettings, open_session
from i2s_flight.types import Frame, Intrinsics
from tests.foresight._service import ServiceProcess, endpoint

PROMPT = "cross the door"


def _frame(w: int = 32, h: int = 24, seed: int = 0, stamp_s: float = 1.0) -> Frame:
    rgb = np.random.default_rng(seed).integers(0, 256, (h, w, 3), dtype=np.uint8)
    return Frame(rgb, stamp_s, Intrinsics.from_fov(w, h, 60.0), index=seed)


def test_zenoh_settings_check_tls_entries(tmp_path: Path) -> None:
    cfg = tmp_path / "tls.yaml"
    cfg.write_text("root_ca_certificate: /etc/ca.pem\nenable_mtls: true\n")
    s = zenoh_settings("tls/localhost:7450", tls=cfg)
    assert s.connect == ("tls/localhost:7450",)
    assert s.extra == {
        "transport/link/tls/root_ca_certificate": "/etc/ca.pem",
        "transport/link/tls/enable_mtls": True,
    }
    with pytest.raises(ValueError, match="root_ca_certificat'"):
        zenoh_settings(tls={"root_ca_certificat": "/x"})
    with pytest.raises(ValueError, match="give one of endpoint, settings, session"):
        RemoteForesight("tcp/127.0.0.1:1", session=object())


# ---------------------------------------------------------------------------- 4. the CLI


def _tls_files(folder: Path) -> dict[str, Path]:
    """A CA and a certificate for localhost signed by it (openssl)."""

    def run(*args: str) -> None:
        subprocess.run(["openssl", *args], cwd=folder, check=True, capture_output=True, timeout=60)

    run(
        "req",
        "-x509",
        "-newkey",
        "rsa:2048",
        "-nodes",
        "-days",
        "2",
        "-subj",
        "/CN=test-ca",
        "-keyout",
        "ca.key",
        "-out",
        "ca.pem",
    )
    (folder / "ext.cnf").write_text("subjectAltName=DNS:localhost,IP:127.0.0.1\n")
    run(
        "req",
        "-newkey",
        "rsa:2048",
        "-nodes",
        "-subj",
        "/CN=localhost",
        "-keyout",
        "srv.key",
        "-out",
        "srv.csr",
    )
    run(
        "x509",
        "-req",
        "-in",
        "srv.csr",
        "-CA",
        "ca.pem",
        "-CAkey",
        "ca.key",
        "-CAcreateserial",
        "-days",
        "2",
        "-extfile",
        "ext.cnf",
        "-out",
        "srv.pem",
    )
    return {"ca": folder / "ca.pem", "cert": folder / "srv.pem", "key": folder / "srv.key"}


async def test_cli_serves_a_backend_by_name_over_tls_and_stops_on_sigterm(tmp_path: Path) -> None:
    if shutil.which("openssl") is None:
        pytest.skip("needs openssl to make a certificate")
    tls = _tls_files(tmp_path)
    server_tls = tmp_path / "server_tls.yaml"
    server_tls.write_text(
        json.dumps({"listen_certificate": str(tls["cert"]), "listen_private_key": str(tls["key"])})
    )
    goal = _frame(32, 24, seed=9).rgb
    cv2.imwrite(str(tmp_path / "goal.png"), cv2.cvtColor(goal, cv2.COLOR_RGB2BGR))
    ep = "tls/localhost:17610"
    service = ServiceProcess(
        [
            "--backend",
            "final-image",
            "-o",
            f"image={tmp_path / 'goal.png'}",
            "--listen",
            ep,
            "--tls-config",
            str(server_tls),
        ]
    )
    try:
        service.wait_ready(60.0)
        assert (
            "READY foresight final-image on i2s/foresight/imagine (listen tls/localhost:17610)"
            in service.output()
        )
        remote = RemoteForesight(ep, tls={"root_ca_certificate": str(tls["ca"])}, timeout_s=20.0)
        try:
            sub = await remote.imagine(Observation(_frame(32, 24)), PROMPT)
        finally:
            await remote.close()
        np.testing.assert_array_equal(sub.rgb, goal)
        assert sub.source == "remote:final-image"
    finally:
        code = service.stop()
    assert code == 0, service.output()
    assert "served in" in service.output() and "foresight service stopped" in service.output()


def test_cli_refuses_an_unknown_backend_a_bad_option_or_a_taken_port(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from i2s_flight.app.cli import app

    for args, message in (
        (["--backend", "nope"], "unknown foresight 'nope'"),
        (["--backend", "final-image", "-o", "image"], "expected k=v"),
        (["--backend", "final-image", "-o", "image=/no/such.png"], "no such image file"),
        (["--backend", "final-image", "--key", "i2s/*/x"], "concrete key"),
        (["--backend", "final-image", "--listen", "nowhere"], "not of the form proto/host:port"),
    ):
        res = CliRunner().invoke(app, ["foresight", "serve", *args])
        assert res.exit_code == 2, (args, res.output)
        assert message in res.output, (args, res.output)
    goal = tmp_path / "goal.png"
    cv2.imwrite(str(goal), np.zeros((8, 8, 3), np.uint8))
    taken = open_session(ZenohSettings.server(endpoint(17613)))
    try:
        args = ["--backend", "final-image", "-o", f"image={goal}", "--listen", endpoint(17613)]
        res = CliRunner().invoke(app, ["foresight", "serve", *args])
    finally:
        taken.close()
    assert res.exit_code == 1, res.output  # the port is taken: an error, not a traceback
