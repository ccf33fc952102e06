"""What the docs/make-*.py scripts share: one `jservo sim --json` run, parsed."""
import json
import subprocess
import sys


def sim(jservo, args):
    """The JSON summary of `jservo sim --json ARGS`; exits with the error if the run fails
    (a diverged run, exit 4, still has a summary)."""
    out = subprocess.run([jservo, "sim", "--json"] + args, capture_output=True, text=True)
    if out.returncode not in (0, 4):
        sys.exit(f"jservo sim {' '.join(args)} failed ({out.returncode}): {out.stderr}")
    return json.loads(out.stdout)
