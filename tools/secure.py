"""``handover secure DIR``: a secure profile, the router on TLS with access control.

Writes into DIR:

- ``ca.pem``, ``router.pem``, ``router.key``: a CA and the router's certificate (made with
  ``openssl``; ``--hosts`` are its subject alternative names);
- ``credentials.txt``: one ``user:password`` line per identity (random passwords), read by
  the router only;
- ``router.json5``: the router's Zenoh configuration: TLS on ``--listen``, user/password
  authentication, and access control that drops, at the router, every ``put`` on
  ``handover/*/decision`` and ``handover/*/gripper/command`` from any identity but
  ``fusion``'s (``operator``, which commands grasps and runs trials, may also put on
  ``gripper/command``: the gripper still refuses a release or an open that names no release
  decision, and only fusion can publish those);
- ``IDENTITY.json5`` for each identity: a client configuration that connects to
  ``--connect`` over TLS, trusts the CA and logs in.

Run the router with ``handover router --zenoh-config DIR/router.json5`` and each service
with ``--zenoh-config DIR/<service>.json5``. A client without credentials, or with a wrong
password, is refused at connect. Keep DIR private: it holds the passwords and the key.
"""

import argparse
import json
import secrets
import subprocess
import sys
from pathlib import Path

IDENTITIES = (
    "world",
    "robot_bridge",
    "gripper",
    "torque_classifier",
    "fingertip_detector",
    "fusion",
    "recorder",
    "operator",
    "monitor",
)
RELEASE_KEYS = ("handover/*/decision", "handover/*/gripper/command")


def _openssl(*argv: str) -> None:
    done = subprocess.run(["openssl", *argv], capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise RuntimeError(f"openssl {' '.join(argv[:2])} failed: {done.stderr.strip()[-500:]}")


def certificates(out: Path, hosts: list[str], days: int = 825) -> None:
    """A CA (ca.pem) and the router's key and certificate signed by it."""
    names = ",".join(
        f"IP:{h}" if h.replace(".", "").isdigit() or ":" in h else f"DNS:{h}" for h in hosts
    )
    ca_key, ca = out / "ca.key", out / "ca.pem"
    _openssl("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", str(days),
             "-subj", "/CN=handover CA", "-keyout", str(ca_key), "-out", str(ca))  # fmt: skip
    key, request, cert = out / "router.key", out / "router.csr", out / "router.pem"
    _openssl("req", "-newkey", "rsa:2048", "-nodes", "-subj", f"/CN={hosts[0]}",
             "-keyout", str(key), "-out", str(request))  # fmt: skip
    extensions = out / "router.ext"
    extensions.write_text(
        f"subjectAltName={names}\nbasicConstraints=CA:FALSE\nextendedKeyUsage=serverAuth\n"
    )
    _openssl("x509", "-req", "-in", str(request), "-CA", str(ca), "-CAkey", str(ca_key),
             "-CAcreateserial", "-days", str(days), "-extfile", str(extensions),
             "-out", str(cert))  # fmt: skip
    for leftover in (request, extensions, out / "ca.srl"):
        leftover.unlink(missing_ok=True)
    for private in (ca_key, key):
        private.chmod(0o600)


def router_config(out: Path, listen: str, identities: list[str]) -> dict:
    others = [i for i in identities if i not in ("fusion", "operator")]
    return {
        "mode": "router",
        "listen": {"endpoints": [listen]},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {
            "link": {
                "tls": {
                    "listen_private_key": str(out / "router.key"),
                    "listen_certificate": str(out / "router.pem"),
                }
            },
            "auth": {"usrpwd": {"dictionary_file": str(out / "credentials.txt")}},
        },
        "access_control": {
            "enabled": True,
            "default_permission": "allow",
            "rules": [
                {
                    "id": "no-release",
                    "messages": ["put", "delete"],
                    "flows": ["ingress"],
                    "permission": "deny",
                    "key_exprs": list(RELEASE_KEYS),
                },
                {
                    "id": "no-decision",
                    "messages": ["put", "delete"],
                    "flows": ["ingress"],
                    "permission": "deny",
                    "key_exprs": ["handover/*/decision"],
                },
            ],
            "subjects": [
                {"id": "services", "usernames": others},
                {"id": "operator", "usernames": ["operator"]},
            ],
            "policies": [
                {"rules": ["no-release"], "subjects": ["services"]},
                {"rules": ["no-decision"], "subjects": ["operator"]},
            ],
        },
    }


def client_config(out: Path, connect: str, user: str, password: str) -> dict:
    return {
        "mode": "client",
        "connect": {"endpoints": [connect]},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {
            "link": {"tls": {"root_ca_certificate": str(out / "ca.pem")}},
            "auth": {"usrpwd": {"user": user, "password": password}},
        },
    }


def write_profile(
    out: Path,
    listen: str = "tls/0.0.0.0:7447",
    connect: str = "tls/localhost:7447",
    hosts: list[str] | None = None,
    identities: list[str] | None = None,
) -> dict[str, str]:
    """Write the profile; return identity → password."""
    out = out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    out.chmod(0o700)
    identities = list(identities or IDENTITIES)
    certificates(out, hosts or ["localhost", "127.0.0.1"])
    passwords = {identity: secrets.token_urlsafe(24) for identity in identities}
    credentials = out / "credentials.txt"
    credentials.write_text("".join(f"{u}:{p}\n" for u, p in passwords.items()))
    credentials.chmod(0o600)
    (out / "router.json5").write_text(json.dumps(router_config(out, listen, identities), indent=2))
    for identity, password in passwords.items():
        path = out / f"{identity}.json5"
        path.write_text(json.dumps(client_config(out, connect, identity, password), indent=2))
        path.chmod(0o600)
    return passwords


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="handover secure",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("dir", type=Path)
    parser.add_argument("--listen", default="tls/0.0.0.0:7447", help="the router's endpoint")
    parser.add_argument("--connect", default="tls/localhost:7447", help="clients' endpoint")
    parser.add_argument(
        "--hosts", default="localhost,127.0.0.1", help="the router's names, for its certificate"
    )
    args = parser.parse_args(argv)
    try:
        write_profile(args.dir, args.listen, args.connect, args.hosts.split(","))
    except (RuntimeError, FileNotFoundError) as error:
        print(f"handover secure: {error}", file=sys.stderr)
        return 2
    print(f"secure profile in {args.dir}: router.json5, one client configuration per identity")
    return 0
