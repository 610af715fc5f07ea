"""TLS to a Dask scheduler, and the one-line refusals of ``nanopos run --scheduler``.

A Dask scheduler runs whatever any client that reaches it submits, on every worker: a plain
``tcp://`` scheduler on a shared network is remote code execution for anyone who can connect.
Dask's answer is TLS with certificates from a CA of the cluster's own (both ends present a
certificate signed by it: mutual authentication).  This module turns the command-line options
``--tls-ca-file``, ``--tls-cert`` and ``--tls-key`` (the names of Dask's own ``dask scheduler``
/ ``dask worker`` flags), or Dask's configuration (``distributed.comm.tls.ca-file``,
``distributed.comm.tls.client.cert`` / ``.key``, e.g. the environment variables
``DASK_DISTRIBUTED__COMM__TLS__CA_FILE``, ``..._CLIENT__CERT``, ``..._CLIENT__KEY``) into a
:class:`distributed.security.Security`, checks every file before anything runs, and names what
went wrong when the scheduler cannot be reached or refuses the handshake.

Every refusal is a :class:`ClusterError` with a one-line message; ``nanopos run`` prints it and
exits with code 2 (:data:`EXIT_CLUSTER`), before any result is touched.
"""

from __future__ import annotations

import ipaddress
import os
import ssl
import stat
from dataclasses import dataclass
from urllib.parse import urlsplit

#: ``nanopos run`` exit code for a refused cluster connection (bad input: nothing ran).
EXIT_CLUSTER = 2

#: Seconds ``nanopos run --scheduler`` waits for the scheduler by default.
CONNECT_TIMEOUT_S = 20.0


class ClusterError(Exception):
    """A cluster connection refused before any case ran; the message is one line."""


@dataclass(frozen=True)
class TlsFiles:
    """The PEM files of ``--tls-ca-file``, ``--tls-cert`` and ``--tls-key`` (None: not given).

    Parameters
    ----------
    ca_file : str or None
        The CA certificate that signed the scheduler's and the workers' certificates.
    cert : str or None
        This client's certificate (it may hold the private key too).
    key : str or None
        The private key of ``cert`` when it is a file of its own.
    """

    ca_file: str | None = None
    cert: str | None = None
    key: str | None = None

    def given(self) -> bool:
        """True when any of the three options was given."""
        return any((self.ca_file, self.cert, self.key))


def scheme(address: str) -> str:
    """The protocol of a scheduler address: ``tls``, ``tcp`` (also for a bare host:port), ...

    Parameters
    ----------
    address : str
        A Dask scheduler address such as ``tls://10.1.2.3:8786``.
    """
    return address.split("://", 1)[0].lower() if "://" in address else "tcp"


def _host(address: str) -> str:
    return urlsplit(address if "://" in address else f"tcp://{address}").hostname or ""


def is_loopback(address: str) -> bool:
    """True when the scheduler address names this machine's loopback (127.0.0.0/8, ::1, localhost).

    Parameters
    ----------
    address : str
        A Dask scheduler address.
    """
    host = _host(address)
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def plain_tcp_warning(address: str) -> str | None:
    """The one-line warning for an unencrypted scheduler that is not on loopback, else None.

    Parameters
    ----------
    address : str
        A Dask scheduler address.
    """
    if scheme(address) != "tcp" or is_loopback(address):
        return None
    return (
        f"warning: scheduler {address} is plain tcp:// off this machine: anyone who can reach it "
        "can run code on every worker; use tls:// with --tls-ca-file, --tls-cert, --tls-key "
        "(docs/master.md#a-study-on-a-shared-cluster)"
    )


def _check_file(option: str, path: str) -> str:
    path = os.path.expanduser(path)
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise ClusterError(f"{option} {path}: no such file") from None
    except OSError as exc:
        raise ClusterError(f"{option} {path}: {exc.strerror or exc}") from None
    if not stat.S_ISREG(st.st_mode):
        raise ClusterError(f"{option} {path}: not a regular file")
    try:
        with open(path, "rb") as f:
            head = f.read(1 << 16)
    except OSError as exc:
        raise ClusterError(f"{option} {path}: cannot be read ({exc.strerror or exc})") from None
    if b"-----BEGIN" not in head:
        raise ClusterError(f"{option} {path}: not a PEM file (no '-----BEGIN' line)")
    return path


def _from_config() -> TlsFiles:
    import dask.config

    get = dask.config.get
    return TlsFiles(
        get("distributed.comm.tls.ca-file", None),
        get("distributed.comm.tls.client.cert", None),
        get("distributed.comm.tls.client.key", None),
    )


def _checked(files: TlsFiles, where: str) -> TlsFiles:
    missing = [opt for opt, v in (("--tls-ca-file", files.ca_file), ("--tls-cert", files.cert)) if not v]
    if missing:
        raise ClusterError(
            f"{where}: TLS needs {' and '.join(missing)} "
            "(--tls-key too when the certificate file holds no key)"
        )
    ca = _check_file("--tls-ca-file", files.ca_file)
    cert = _check_file("--tls-cert", files.cert)
    key = _check_file("--tls-key", files.key) if files.key else None
    try:
        ssl.create_default_context(cafile=ca)
    except ssl.SSLError as exc:
        raise ClusterError(f"--tls-ca-file {ca}: not a CA certificate ({exc.reason or exc})") from None
    try:
        ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT).load_cert_chain(cert, key)
    except ssl.SSLError as exc:
        what = f"--tls-cert {cert}" + (f" with --tls-key {key}" if key else "")
        raise ClusterError(f"{what}: not a certificate and its private key ({exc.reason or exc})") from None
    return TlsFiles(ca, cert, key)


def cluster_security(scheduler: str | None, executor: str, files: TlsFiles = TlsFiles()):
    """The :class:`distributed.security.Security` of a run, or None for plain TCP.

    Parameters
    ----------
    scheduler : str or None
        ``--scheduler`` (an existing cluster), or None.
    executor : str
        ``--executor`` (``local`` or ``dask``: a LocalCluster started by the run).
    files : TlsFiles
        The command-line TLS options; where none is given for a ``tls://`` scheduler, Dask's
        configuration is used.

    Raises
    ------
    ClusterError
        TLS asked for without certificates, a file missing, unreadable or not PEM, options
        given to a run that uses no Dask, or to a ``tcp://`` scheduler.
    """
    from distributed.security import Security

    if scheduler:
        proto = scheme(scheduler)
        if proto not in ("tcp", "tls"):
            raise ClusterError(
                f"--scheduler {scheduler}: protocol {proto}:// is not supported (tcp:// or tls://)"
            )
        if proto == "tcp":
            if files.given():
                raise ClusterError(f"--scheduler {scheduler}: the TLS options need a tls:// address")
            return None
        use = _checked(files if files.given() else _from_config(), f"--scheduler {scheduler}")
        return Security(
            tls_ca_file=use.ca_file, tls_client_cert=use.cert, tls_client_key=use.key, require_encryption=True
        )
    if not files.given():
        return None
    if executor != "dask":
        raise ClusterError(
            "--tls-ca-file/--tls-cert/--tls-key: they secure a Dask cluster; "
            "use --executor dask or --scheduler tls://..."
        )
    use = _checked(files, "--executor dask")
    # One certificate for the scheduler, the workers and this client of a LocalCluster.
    return Security(
        tls_ca_file=use.ca_file,
        require_encryption=True,
        tls_scheduler_cert=use.cert,
        tls_scheduler_key=use.key,
        tls_worker_cert=use.cert,
        tls_worker_key=use.key,
        tls_client_cert=use.cert,
        tls_client_key=use.key,
    )


def _root_cause(exc: BaseException) -> BaseException:
    seen = set()
    while id(exc) not in seen:
        seen.add(id(exc))
        nxt = exc.__cause__ or exc.__context__
        if nxt is None:
            break
        if isinstance(exc, ssl.SSLError):
            break
        exc = nxt
    return exc


def connect(scheduler: str, security=None, timeout: float = CONNECT_TIMEOUT_S):
    """A :class:`distributed.Client` of the scheduler, or a :class:`ClusterError` naming why not.

    Parameters
    ----------
    scheduler : str
        The scheduler address.
    security : distributed.security.Security or None
        From :func:`cluster_security`.
    timeout : float
        Seconds to wait for the scheduler before giving up.
    """
    from distributed import Client

    try:
        return Client(scheduler, timeout=f"{timeout}s", security=security)
    except Exception as exc:  # noqa: BLE001 - every failure becomes one line naming the scheduler
        root = _root_cause(exc)
        text = " ".join(str(root).split()) or type(root).__name__
        if isinstance(root, ssl.SSLError) or "SSL" in text or "certificate" in text.lower():
            raise ClusterError(
                f"scheduler {scheduler}: the TLS handshake failed ({text}); is "
                "--tls-ca-file the CA that signed the scheduler's certificate?"
            ) from None
        if isinstance(exc, (OSError, TimeoutError)) or "Timed out" in text:
            raise ClusterError(
                f"scheduler {scheduler}: not reachable within {timeout:g} s ({text})"
            ) from None
        raise ClusterError(f"scheduler {scheduler}: {type(root).__name__}: {text}") from None
