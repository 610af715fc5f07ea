"""TLS to the Dask scheduler (nanopos.experiments.cluster_security): certificates made here
(a CA of the test's own, one certificate for the scheduler, the worker and the client), a
TLS scheduler and worker on 127.0.0.1 started and stopped by the test; the TLS run's cases
equal a local run's bit for bit; every refusal is exit 2 with one line naming the scheduler
or the file, before any result is touched."""

import datetime
import ipaddress
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from nanopos.experiments.campaign import run_scenario
from nanopos.experiments.cluster_security import (
    ClusterError,
    TlsFiles,
    cluster_security,
    connect,
    is_loopback,
    plain_tcp_warning,
)
from nanopos.experiments.runner import fmu_paths
from nanopos.experiments.scenario import check_against_fmus, load_scenario

ROOT = Path(__file__).resolve().parents[2]
MC_CI = ROOT / "scenarios" / "montecarlo_ci.toml"
KEYS = (
    "id",
    "status",
    "max_error_um",
    "rms_error_um",
    "mean_error_um",
    "u_rms_V",
    "u_peak_V",
    "saturation_count",
    "params",
    "drawn",
)
SAMPLES = 1  # 4 cases: GFNTSMC and PID x feedforward on/off on one drawn plant


# ---- certificates -------------------------------------------------------------------------
def _make_ca(folder: Path, name: str):
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    key = ec.generate_private_key(ec.SECP256R1())
    subject = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, name)])
    now = datetime.datetime.now(datetime.timezone.utc)
    cert = (
        x509.CertificateBuilder()
        .subject_name(subject)
        .issuer_name(subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(days=1))
        .add_extension(x509.BasicConstraints(ca=True, path_length=None), critical=True)
        .sign(key, hashes.SHA256())
    )
    path = folder / f"{name}.pem"
    path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    return key, cert, path


def _make_leaf(folder: Path, name: str, ca_key, ca_cert):
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    key = ec.generate_private_key(ec.SECP256R1())
    now = datetime.datetime.now(datetime.timezone.utc)
    cert = (
        x509.CertificateBuilder()
        .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, name)]))
        .issuer_name(ca_cert.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(days=1))
        .add_extension(
            x509.SubjectAlternativeName(
                [x509.IPAddress(ipaddress.ip_address("127.0.0.1")), x509.DNSName("localhost")]
            ),
            critical=False,
        )
        .add_extension(
            x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
            critical=False,
        )
        .sign(ca_key, hashes.SHA256())
    )
    crt, pem = folder / f"{name}.crt", folder / f"{name}.key"
    crt.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    pem.write_bytes(
        key.private_bytes(
            serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
        )
    )
    return crt, pem


@pytest.fixture(scope="module")
def certs(tmp_path_factory):
    d = tmp_path_factory.mktemp("certs")
    ca_key, ca_cert, ca = _make_ca(d, "cluster-ca")
    crt, key = _make_leaf(d, "node", ca_key, ca_cert)
    other_key, other_cert, other_ca = _make_ca(d, "other-ca")
    other_crt, other_pem = _make_leaf(d, "stranger", other_key, other_cert)
    return {
        "ca": ca,
        "cert": crt,
        "key": key,
        "other_ca": other_ca,
        "other_cert": other_crt,
        "other_key": other_pem,
    }


# ---- a TLS scheduler and worker on 127.0.0.1 ---------------------------------------------------
def _files(c, who=""):
    return TlsFiles(str(c[f"{who}ca"]), str(c[f"{who}cert"]), str(c[f"{who}key"]))


def _tls_args(c):
    return ["--tls-ca-file", str(c["ca"]), "--tls-cert", str(c["cert"]), "--tls-key", str(c["key"])]


def _stop(procs):
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
    for p in procs:
        try:
            p.wait(timeout=15)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


@pytest.fixture(scope="module")
def tls_cluster(certs, tmp_path_factory):
    d = tmp_path_factory.mktemp("cluster")
    sfile = d / "scheduler.json"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT / "src"), os.environ.get("PYTHONPATH", "")])}
    procs = [
        subprocess.Popen(
            [
                sys.executable,
                "-m",
                "distributed.cli.dask_scheduler",
                "--protocol",
                "tls",
                "--host",
                "127.0.0.1",
                "--port",
                "0",
                "--no-dashboard",
                "--scheduler-file",
                str(sfile),
                *_tls_args(certs),
            ],
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
    ]
    try:
        t0 = time.monotonic()
        while not sfile.is_file() or not sfile.read_text().strip():
            assert procs[0].poll() is None, "the TLS scheduler exited"
            assert time.monotonic() - t0 < 60, "the TLS scheduler did not start within 60 s"
            time.sleep(0.2)
        addr = json.loads(sfile.read_text())["address"]
        assert addr.startswith("tls://127.0.0.1:")
        procs.append(
            subprocess.Popen(
                [
                    sys.executable,
                    "-m",
                    "distributed.cli.dask_worker",
                    addr,
                    "--nthreads",
                    "1",
                    "--nworkers",
                    "1",
                    "--no-dashboard",
                    "--local-directory",
                    str(d / "worker"),
                    *_tls_args(certs),
                ],
                env=env,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
        )
        sec = cluster_security(addr, "dask", _files(certs))
        with connect(addr, sec) as c:
            c.wait_for_workers(1, timeout=60)
        yield addr
    finally:
        _stop(procs)


def _scenario():
    sc = load_scenario(MC_CI, samples=SAMPLES)
    fmus = {m: str(p) for m, p in fmu_paths().items()}
    check_against_fmus(sc, fmus)
    return sc, fmus


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    sc, fmus = _scenario()
    _, res, _ = run_scenario(sc, fmus, tmp_path_factory.mktemp("ref"), executor="local", jobs=1, bar=False)
    assert all(r["status"] == "ok" for r in res)
    return res


def _same(a, b):
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        for k in KEYS:
            assert x.get(k) == y.get(k), (x["id"], k, x.get(k), y.get(k))  # bit-identical


def _cli(*args, timeout=180):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT / "src"), os.environ.get("PYTHONPATH", "")])}
    return subprocess.run(
        [sys.executable, "-m", "nanopos.experiments.cli", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=env,
        cwd=ROOT,
    )


def _one_line_error(r, *words):
    assert r.returncode == 2, (r.returncode, r.stderr[-2000:])
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), r.stderr[-2000:]
    for w in words:
        assert w in lines[0], (w, lines[0])
    assert "Traceback" not in r.stderr


# ---- the run ---------------------------------------------------------------------------------
@pytest.mark.fmu
@pytest.mark.slow
def test_tls_scheduler_run_equals_local(tls_cluster, certs, reference, tmp_path):
    sc, fmus = _scenario()
    sec = cluster_security(tls_cluster, "dask", _files(certs))
    _, res, meta = run_scenario(sc, fmus, tmp_path, scheduler=tls_cluster, security=sec, bar=False)
    assert meta["scheduler"] == tls_cluster and meta["jobs"] == 1
    _same(res, reference)


@pytest.mark.fmu
@pytest.mark.slow
def test_tls_from_dask_configuration(tls_cluster, certs, reference, tmp_path):
    """Dask's own configuration keeps working: no option, the certificates from dask.config."""
    import dask.config

    sc, fmus = _scenario()
    with dask.config.set(
        {
            "distributed.comm.tls.ca-file": str(certs["ca"]),
            "distributed.comm.tls.client.cert": str(certs["cert"]),
            "distributed.comm.tls.client.key": str(certs["key"]),
        }
    ):
        sec = cluster_security(tls_cluster, "dask")
    _, res, _ = run_scenario(sc, fmus, tmp_path, scheduler=tls_cluster, security=sec, bar=False)
    _same(res, reference)


@pytest.mark.fmu
@pytest.mark.slow
def test_cli_tls_run_and_wrong_ca_refused(tls_cluster, certs, tmp_path):
    out = tmp_path / "out"
    r = _cli(
        "run",
        MC_CI,
        "--samples",
        SAMPLES,
        "--scheduler",
        tls_cluster,
        *_tls_args(certs),
        "--out",
        out,
        "--quiet",
    )
    assert r.returncode == 0, r.stderr[-3000:]
    assert (out / "montecarlo_ci" / "cases.parquet").is_file()
    before = sorted(p.name for p in (out / "montecarlo_ci").iterdir())
    # a client whose certificate another CA signed, trusting that CA: the handshake is refused
    r = _cli(
        "run",
        MC_CI,
        "--samples",
        SAMPLES,
        "--scheduler",
        tls_cluster,
        "--tls-ca-file",
        certs["other_ca"],
        "--tls-cert",
        certs["other_cert"],
        "--tls-key",
        certs["other_key"],
        "--scheduler-timeout",
        5,
        "--out",
        out,
        "--quiet",
    )
    _one_line_error(r, tls_cluster, "TLS handshake failed")
    assert sorted(p.name for p in (out / "montecarlo_ci").iterdir()) == before  # earlier results kept


@pytest.mark.fmu
@pytest.mark.slow
def test_local_dask_cluster_with_tls(certs, reference, tmp_path):
    sc, fmus = _scenario()
    sec = cluster_security(None, "dask", _files(certs))
    seen = []
    _, res, meta = run_scenario(
        sc,
        fmus,
        tmp_path,
        executor="dask",
        jobs=1,
        security=sec,
        bar=False,
        on_executor=lambda ex: seen.append(ex.client.scheduler.address),
    )
    assert seen[0].startswith("tls://")
    _same(res, reference)


# ---- refusals -------------------------------------------------------------------------------
def test_wrong_ca_refused_by_connect(tls_cluster, certs):
    sec = cluster_security(tls_cluster, "dask", _files(certs, "other_"))
    with pytest.raises(ClusterError, match="TLS handshake failed"):
        connect(tls_cluster, sec, timeout=5)


def test_tls_address_without_certificates_refused():
    import dask.config
    import distributed  # noqa: F401 - loads Dask's distributed.* configuration

    with dask.config.set(
        {
            "distributed.comm.tls.ca-file": None,
            "distributed.comm.tls.client.cert": None,
            "distributed.comm.tls.client.key": None,
        }
    ):
        with pytest.raises(ClusterError, match=r"TLS needs --tls-ca-file and --tls-cert"):
            cluster_security("tls://127.0.0.1:8786", "dask")


def test_cli_tls_address_without_certificates(tmp_path):
    env_clean = {k: v for k, v in os.environ.items() if not k.startswith("DASK_DISTRIBUTED__COMM__TLS")}
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "nanopos.experiments.cli",
            "run",
            str(MC_CI),
            "--samples",
            "1",
            "--scheduler",
            "tls://127.0.0.1:1",
            "--out",
            str(tmp_path),
            "--quiet",
        ],
        capture_output=True,
        text=True,
        timeout=180,
        cwd=ROOT,
        env={
            **env_clean,
            "PYTHONPATH": os.pathsep.join([str(ROOT / "src"), os.environ.get("PYTHONPATH", "")]),
        },
    )
    _one_line_error(r, "tls://127.0.0.1:1", "--tls-ca-file")
    assert not (tmp_path / "montecarlo_ci").exists()


def test_certificate_files_checked(certs, tmp_path):
    good = _files(certs)
    addr = "tls://127.0.0.1:8786"
    with pytest.raises(ClusterError, match=r"--tls-ca-file .*missing\.pem: no such file"):
        cluster_security(addr, "dask", TlsFiles(str(tmp_path / "missing.pem"), good.cert, good.key))
    with pytest.raises(ClusterError, match=r"--tls-cert .*: not a regular file"):
        cluster_security(addr, "dask", TlsFiles(good.ca_file, str(tmp_path), good.key))
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    with pytest.raises(ClusterError, match=r"--tls-key .*fifo: not a regular file"):
        cluster_security(addr, "dask", TlsFiles(good.ca_file, good.cert, str(fifo)))
    junk = tmp_path / "junk.pem"
    junk.write_text("not a certificate\n")
    with pytest.raises(ClusterError, match=r"--tls-ca-file .*junk\.pem: not a PEM file"):
        cluster_security(addr, "dask", TlsFiles(str(junk), good.cert, good.key))
    with pytest.raises(ClusterError, match=r"not a certificate and its private key"):
        cluster_security(addr, "dask", TlsFiles(good.ca_file, good.cert, str(certs["other_key"])))
    with pytest.raises(ClusterError, match=r"TLS options need a tls:// address"):
        cluster_security("tcp://127.0.0.1:8786", "dask", good)
    with pytest.raises(ClusterError, match=r"use --executor dask or --scheduler tls://"):
        cluster_security(None, "local", good)
    with pytest.raises(ClusterError, match=r"protocol ucx:// is not supported"):
        cluster_security("ucx://127.0.0.1:8786", "dask")
    assert cluster_security("tcp://127.0.0.1:8786", "dask") is None
    assert cluster_security(None, "local") is None


def test_unreachable_scheduler_is_bounded(certs):
    import socket

    with socket.socket() as s:  # a port on loopback nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    addr = f"tls://127.0.0.1:{port}"
    sec = cluster_security(addr, "dask", _files(certs))
    t0 = time.monotonic()
    with pytest.raises(ClusterError, match=rf"scheduler {addr}: not reachable within 2 s"):
        connect(addr, sec, timeout=2)
    assert time.monotonic() - t0 < 15  # 2 s of retries plus the client's own teardown


def test_plain_tcp_off_loopback_warns():
    # addresses are only parsed here, never contacted
    assert plain_tcp_warning("tcp://127.0.0.1:8786") is None
    assert plain_tcp_warning("tcp://localhost:8786") is None
    assert plain_tcp_warning("tcp://[::1]:8786") is None
    assert plain_tcp_warning("tls://203.0.113.7:8786") is None
    w = plain_tcp_warning("tcp://203.0.113.7:8786")
    assert w and "\n" not in w and "203.0.113.7" in w and "--tls-ca-file" in w
    assert plain_tcp_warning("scheduler.example:8786")  # bare host:port is tcp
    assert is_loopback("tcp://127.5.0.1:1") and not is_loopback("tcp://10.0.0.1:1")
