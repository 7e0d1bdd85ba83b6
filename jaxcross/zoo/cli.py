"""``python -m jaxcross.zoo ZOO``: check a zoo and list its models."""

from __future__ import annotations

import sys
from collections.abc import Sequence

from jaxcross.zoo.format import ZooError
from jaxcross.zoo.read import load


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m jaxcross.zoo PATH``: check a zoo and print a one-line summary per model."""
    args = list(sys.argv[1:] if argv is None else argv)
    if len(args) != 1 or args[0] in ("-h", "--help"):
        print("usage: python -m jaxcross.zoo ZOO  (run folder, .safetensors or manifest .json)")
        return 2
    try:
        zoo = load(args[0])
    except ZooError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    if "legacy" not in zoo.manifest:
        check = "sha256 of the weights, every model and the manifest verified"
    elif zoo.verified:
        check = "the study's published zoo: weights and manifest match their pinned sha256"
    else:
        check = "published format: per-model hashes checked; its manifest has no hash to check"
    print(f"{zoo.path}: {len(zoo)} models, layers {zoo.network['layers']}, {check}")
    print(f"sha256 {zoo.sha256}")
    for m in zoo.models:
        theta = "" if m.theta is None else f" theta={m.theta}"
        print(f"  {m.index:4d} {m.name:24s} {m.reward}{theta} steps={m.training_steps}")
    return 0
