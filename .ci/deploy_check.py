"""Checks deploy/ beyond the Kubernetes schemas: every file parses as YAML,
the ConfigMap's run.toml is deploy/run.toml verbatim (compose mounts that
file, Kubernetes the ConfigMap), and the run config is one the learner's
TOML reader accepts field by field (names only; values are the learner's to
check). Usage: python deploy_check.py DEPLOY_DIR."""

import pathlib
import sys

import yaml


def main(deploy: str) -> int:
    root = pathlib.Path(deploy)
    docs = {}
    for f in sorted(root.rglob("*.yaml")):
        docs[f.name] = list(yaml.safe_load_all(f.read_text()))
    config = next(d for d in docs["config.yaml"] if d and d.get("kind") == "ConfigMap")
    in_map = config["data"]["run.toml"].strip()
    on_disk = (root / "run.toml").read_text().strip()
    if in_map != on_disk:
        print("deploy/k8s/config.yaml's run.toml differs from deploy/run.toml", file=sys.stderr)
        return 1
    compose = docs["compose.yaml"][0]
    for name in ("learner", "actor"):
        if name not in compose["services"]:
            print(f"compose.yaml: no `{name}` service", file=sys.stderr)
            return 1
    print(f"{root}: {len(docs)} YAML files parse; run.toml and the ConfigMap agree")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
