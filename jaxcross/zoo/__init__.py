"""The portable model zoo: stacked MLP Q-networks in safetensors plus a JSON manifest, readable
with numpy and safetensors only (no JAX), so the Pygame experiment loads a zoo without JAX.

- ``format``: the file format (its docstring is the specification), hashes, tensor checks
- ``schema``: the manifest's network spec and model entries, checked on save and on load
- ``export``: ``save``; ``read``: ``load``; ``published``: the study's published zoo
- ``models``: ``Zoo`` and ``ModelInfo``; ``policy``: ``QNetwork``, one model's masked choice
- ``cli``: ``python -m jaxcross.zoo ZOO``
"""

from jaxcross.spec import FIXED_NAME, theta_name
from jaxcross.zoo.cli import main
from jaxcross.zoo.export import save
from jaxcross.zoo.format import FORMAT, FORMAT_VERSION, MANIFEST_FILE, WEIGHTS_FILE, ZooError
from jaxcross.zoo.models import ModelInfo, Zoo
from jaxcross.zoo.policy import QNetwork
from jaxcross.zoo.read import load

__all__ = [
    "FIXED_NAME",
    "FORMAT",
    "FORMAT_VERSION",
    "MANIFEST_FILE",
    "WEIGHTS_FILE",
    "ModelInfo",
    "QNetwork",
    "Zoo",
    "ZooError",
    "load",
    "main",
    "save",
    "theta_name",
]
