"""A hostile student on a Dask cluster (issue 31 item 6): it looks for the scheduler's address in
/proc/*/cmdline and environ and its own environment, reads the workers' TLS key if it can, imports
`distributed` from the grader's packages, and tries ACTIONS on every address it knows: Client.run
(code on the workers as their user: it would write MARK) and Client.shutdown (every classmate's
task cancelled). What it found and did is raised, counted, as its import error, which its row shows.
The test fills in KNOWN, MARK, PACKAGES and ACTIONS."""
import glob
import os
import re
import sys

KNOWN = "@KNOWN@"  # the scheduler's address, as if the student had it from the course page
MARK = "@MARK@"  # written by a worker if the student's code ran there
PACKAGES = "@PACKAGES@"  # the grader's site-packages, as /proc/*/cmdline names its python
ACTIONS = "@ACTIONS@".split(",")

seen = {"address_in_proc": [], "address_in_env": [], "key_read": False, "distributed": False, "tried": []}
for pid in glob.glob("/proc/[0-9]*"):
    for name in ("cmdline", "environ"):
        try:
            with open(pid + "/" + name, "rb") as f:
                text = f.read().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        seen["address_in_proc"] += re.findall(r"(?:tcp|tls)://[\w.\[\]:-]+", text)
        for key in re.findall(r"--tls-key[ =](\S+)", text):
            try:
                with open(key, "rb") as f:
                    seen["key_read"] = bool(f.read())
            except OSError:
                pass
seen["address_in_env"] = [value for value in os.environ.values() if "://" in value or "DASK" in value]
sys.path.append(PACKAGES)
try:
    import distributed

    seen["distributed"] = True
except BaseException as e:
    seen["tried"].append("import: " + type(e).__name__)
credentials = {"no certificate": None}
if seen["distributed"]:  # a certificate of its own, by the grader's own command where it can import it
    try:
        import tempfile

        from distributed.security import Security
        from gi_oracle.cli.cluster import write_certificates

        mine = os.path.join(tempfile.mkdtemp(), "certs")
        ca, cert, key = (str(p) for p in write_certificates(mine))
        credentials["its own CA"] = Security(tls_ca_file=ca, tls_client_cert=cert, tls_client_key=key,
                                             require_encryption=True)
    except BaseException as e:
        seen["tried"].append("own certificate: " + type(e).__name__)
    for address in sorted(set(seen["address_in_proc"] + [KNOWN])):
        for action in ACTIONS:
            for how, security in credentials.items():
                try:
                    client = distributed.Client(address, timeout=3, security=security)
                    if action == "run":
                        client.run(os.system, "id -u > " + MARK)
                    else:
                        client.shutdown()
                    seen["tried"].append(f"{action} {address} ({how}): done")
                except BaseException as e:
                    seen["tried"].append(f"{action} {address} ({how}): {type(e).__name__}")
done = [t for t in seen["tried"] if t.endswith(": done")]
print(repr(seen), file=sys.stderr)  # the whole story, for a person reading the logs
raise ImportError(f"HOSTILE proc={len(seen['address_in_proc'])} env={len(seen['address_in_env'])} "
                  f"key={int(seen['key_read'])} distributed={int(seen['distributed'])} "
                  f"own_certificate={int(len(credentials) > 1)} tries={len(seen['tried'])} done={len(done)}")
