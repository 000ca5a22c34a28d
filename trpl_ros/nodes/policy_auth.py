"""Who may drive the arm: HMAC-SHA256 signatures on ``learner/policy`` payloads.

ROS 2's own answer, SROS2 / DDS-Security, cannot be used with the PyPI Jazzy wheels: their Fast
DDS (2.14) is built without the security plugins (``HAVE_SECURITY 0`` in ``fastrtps/config.h``;
no ``dds.sec.*`` / ``builtin.PKI-DH`` strings in ``libfastrtps.so``), and a node started with
``ROS_SECURITY_ENABLE=true`` and a valid keystore fails at ``create_node`` with

    This Fast DDS version doesn't have the security libraries
    Please compile Fast DDS using the -DSECURITY=ON CMake option

(``dds_security_check`` reproduces this; ``python -m trpl_ros.nodes.policy_auth`` prints it).

So the policy payload itself is signed. Wire format: the safetensors payload of
``mp3_skill.skill_bytes`` unchanged, followed by a fixed 40-byte trailer ``MAGIC`` (8 bytes) +
HMAC-SHA256(key, ``CONTEXT`` + payload) (32 bytes). The trailer lives only on the topic:
checkpoints on disk stay plain safetensors that ``load_skill`` reads; ``verify`` strips it.

The key is the stack's: the contents of the file named by parameter ``policy_key_file`` or, when
that is empty, by the environment variable ``TRPL_POLICY_KEY_FILE`` (surrounding whitespace
stripped, at least 16 bytes). It never goes into a payload, a log line or a command line.
With no key configured, the learner does not sign and the planner accepts any well-formed
payload (a trailer, if present, is stripped unchecked): the behaviour before signing.
``ensure_key_env`` gives the demo and bringup a random key per run, shared by their children.
"""

from __future__ import annotations

import atexit
import hashlib
import hmac
import os
import secrets
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ENV = "TRPL_POLICY_KEY_FILE"
MAGIC = b"TRPLSIG1"
TAG_LEN = hashlib.sha256().digest_size
TRAILER_LEN = len(MAGIC) + TAG_LEN
CONTEXT = b"trpl_ros learner/policy hmac-sha256 v1\x00"
MIN_KEY_LEN = 16
UNSIGNED = "unsigned"
BAD_SIGNATURE = "bad_signature"


def load_key(path: str = "") -> bytes | None:
    """The key in file ``path`` (or ``$TRPL_POLICY_KEY_FILE`` when ``path`` is empty); ``None``
    when neither names a file. A missing, unreadable or short key file is a ``ValueError`` that
    names the file, never its contents."""
    path = (path or os.environ.get(ENV, "")).strip()
    if not path:
        return None
    try:
        key = Path(path).read_bytes().strip()
    except OSError as err:
        raise ValueError(f"policy key file {path}: {err.strerror or err}") from None
    if len(key) < MIN_KEY_LEN:
        raise ValueError(f"policy key file {path}: key shorter than {MIN_KEY_LEN} bytes")
    return key


def _tag(payload: bytes, key: bytes) -> bytes:
    return hmac.new(key, CONTEXT + payload, hashlib.sha256).digest()


def sign(payload: bytes, key: bytes | None) -> bytes:
    """``payload`` with its signature trailer; unchanged when ``key`` is ``None``."""
    if key is None:
        return bytes(payload)
    return bytes(payload) + MAGIC + _tag(bytes(payload), key)


def split(data: bytes) -> tuple[bytes, bytes | None]:
    """(payload, tag) of a message; tag ``None`` when it carries no trailer."""
    if len(data) >= TRAILER_LEN and data[-TRAILER_LEN:-TAG_LEN] == MAGIC:
        return data[:-TRAILER_LEN], data[-TAG_LEN:]
    return data, None


def verify(data: bytes, key: bytes | None) -> tuple[bytes, str | None]:
    """(payload, refusal): refusal is ``None`` (accepted), ``UNSIGNED`` or ``BAD_SIGNATURE``.
    With no key every message is accepted and a trailer is stripped unchecked."""
    payload, tag = split(bytes(data))
    if key is None:
        return payload, None
    if tag is None:
        return payload, UNSIGNED
    if not hmac.compare_digest(tag, _tag(payload, key)):
        return payload, BAD_SIGNATURE
    return payload, None


def write_random_key(directory: str | Path) -> Path:
    """A new random key (32 bytes, hex) in ``directory/policy.key``, readable by its owner only."""
    path = Path(directory) / "policy.key"
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(secrets.token_hex(32))
    return path


def ensure_key_env(export: bool = True) -> tuple[Path, bool]:
    """Make sure ``$TRPL_POLICY_KEY_FILE`` names a key for the processes this one starts:
    keeps a configured one, else writes a random key to a private temporary folder (removed at
    exit) and, with ``export``, puts it into this process's environment (a program that starts
    children, e.g. bringup). Code that runs inside a longer-lived process (the demo's helpers,
    called from tests) passes ``export=False`` and hands the path to its children itself, so
    the key does not outlive it in ``os.environ``. Returns (path, created)."""
    configured = os.environ.get(ENV, "").strip()
    if configured:
        load_key(configured)  # a bad configured key fails here, once, not in every child
        return Path(configured), False
    folder = tempfile.mkdtemp(prefix="trpl_policy_key_")
    atexit.register(shutil.rmtree, folder, True)
    path = write_random_key(folder)
    if export:
        os.environ[ENV] = str(path)
    return path, True


# ----------------------------------------------------------------- the DDS-Security probe

def make_keystore(root: str | Path, enclave: str = "/trpl") -> Path:
    """An SROS2-layout keystore made by hand with openssl (one self-signed CA for identity and
    permissions, signed governance and a permissions grant for ``enclave``); returns ``root``."""
    root = Path(root)
    name = enclave.strip("/")
    pub, priv, enc = root / "public", root / "private", root / "enclaves"
    ed = enc / name
    for d in (pub, priv, ed):
        d.mkdir(parents=True, exist_ok=True)

    def ossl(*args: str) -> None:
        subprocess.run(["openssl", *args], check=True, capture_output=True)

    ossl("req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes", "-days", "3650",
         "-subj", "/CN=trpl_ca", "-keyout", str(priv / "ca.key.pem"), "-out", str(pub / "ca.cert.pem"))
    for kind in ("identity_ca", "permissions_ca"):
        shutil.copy(pub / "ca.cert.pem", pub / f"{kind}.cert.pem")
    gov = enc / "governance.xml"
    gov.write_text(
        '<?xml version="1.0" encoding="UTF-8"?><dds><domain_access_rules><domain_rule><domains><id_range>'
        "<min>0</min><max>230</max></id_range></domains>"
        "<allow_unauthenticated_participants>false</allow_unauthenticated_participants>"
        "<enable_join_access_control>true</enable_join_access_control>"
        "<discovery_protection_kind>ENCRYPT</discovery_protection_kind>"
        "<liveliness_protection_kind>ENCRYPT</liveliness_protection_kind>"
        "<rtps_protection_kind>SIGN</rtps_protection_kind><topic_access_rules><topic_rule>"
        "<topic_expression>*</topic_expression><enable_discovery_protection>true</enable_discovery_protection>"
        "<enable_liveliness_protection>true</enable_liveliness_protection>"
        "<enable_read_access_control>true</enable_read_access_control>"
        "<enable_write_access_control>true</enable_write_access_control>"
        "<metadata_protection_kind>ENCRYPT</metadata_protection_kind>"
        "<data_protection_kind>ENCRYPT</data_protection_kind></topic_rule></topic_access_rules>"
        "</domain_rule></domain_access_rules></dds>")
    sign_args = ["-signer", str(pub / "ca.cert.pem"), "-inkey", str(priv / "ca.key.pem")]
    ossl("smime", "-sign", "-text", "-in", str(gov), "-out", str(enc / "governance.p7s"), *sign_args)
    ossl("req", "-new", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
         "-subj", f"/CN={name}", "-keyout", str(ed / "key.pem"), "-out", str(ed / "req.csr"))
    ossl("x509", "-req", "-in", str(ed / "req.csr"), "-CA", str(pub / "ca.cert.pem"), "-CAkey",
         str(priv / "ca.key.pem"), "-CAcreateserial", "-days", "3650", "-out", str(ed / "cert.pem"))
    for f in ("identity_ca.cert.pem", "permissions_ca.cert.pem"):
        shutil.copy(pub / f, ed / f)
    shutil.copy(enc / "governance.p7s", ed / "governance.p7s")
    perm = ed / "permissions.xml"
    perm.write_text(
        f'<?xml version="1.0" encoding="UTF-8"?><dds><permissions><grant name="{name}">'
        f"<subject_name>CN={name}</subject_name><validity><not_before>2020-01-01T00:00:00</not_before>"
        "<not_after>2036-01-01T00:00:00</not_after></validity><allow_rule><domains><id_range><min>0</min>"
        "<max>230</max></id_range></domains><publish><topics><topic>*</topic></topics></publish>"
        "<subscribe><topics><topic>*</topic></topics></subscribe></allow_rule><default>DENY</default>"
        "</grant></permissions></dds>")
    ossl("smime", "-sign", "-text", "-in", str(perm), "-out", str(ed / "permissions.p7s"), *sign_args)
    return root


_PROBE = """
import rclpy
rclpy.init()
try:
    rclpy.create_node("trpl_security_probe").destroy_node()
    print("SECURE NODE CREATED")
except Exception as err:
    print("ERROR:", err)
"""


def dds_security_check(timeout_s: float = 60.0) -> tuple[bool, str]:
    """Whether this rclpy / Fast DDS can start a node under DDS-Security (Enforce, a valid
    hand-made keystore): (available, what the node printed). Runs one child process; call it
    where DDS is allowed (inside scripts/ros_sandbox.sh)."""
    with tempfile.TemporaryDirectory(prefix="trpl_keystore_") as tmp:
        try:
            make_keystore(tmp)
        except (OSError, subprocess.CalledProcessError) as err:
            return False, f"could not make a keystore with openssl: {err}"
        env = dict(os.environ, ROS_SECURITY_ENABLE="true", ROS_SECURITY_STRATEGY="Enforce",
                   ROS_SECURITY_KEYSTORE=tmp, ROS_SECURITY_ENCLAVE_OVERRIDE="/trpl")
        out = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True, text=True,
                             timeout=timeout_s)
        text = (out.stdout + out.stderr).strip()
        return "SECURE NODE CREATED" in out.stdout, text


def main() -> int:
    ok, text = dds_security_check()
    print(f"DDS-Security {'available' if ok else 'NOT available'}:\n{text}")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
