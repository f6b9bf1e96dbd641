"""Install the SAC-Beta reproduction harness: ``pip install -e .[test]``."""

from pathlib import Path

from setuptools import setup

HERE = Path(__file__).parent


def requirements(name: str) -> list[str]:
    lines = (HERE / name).read_text().splitlines()
    return [line.strip() for line in lines if line.strip() and not line.startswith("#")]


setup(
    name="sac-beta-repro",
    version="0.1.0",
    description="Reference reproduction harness for 'Soft Actor-Critic with Beta Policy via "
    "Implicit Reparameterization Gradients' (Della Libera, 2023)",
    long_description=(HERE / "README.md").read_text() if (HERE / "README.md").exists() else "",
    long_description_content_type="text/markdown",
    python_requires=">=3.11,<3.12",
    packages=["analysis", "campaign", "distributions", "harness", "harness.sweep"],
    py_modules=["mujoco_sac", "evaluate", "plot", "sweep", "paper_results"],
    install_requires=requirements("requirements.txt"),
    extras_require={
        "test": requirements("requirements-test.txt"),
        "ray": ["ray==2.60.0"],
        "bench": ["stable-baselines3==2.9.2"],  # the peer of benchmarks/throughput.py
        "wandb": ["wandb==0.32.0"],  # --logger wandb (harness/tracking.py)
    },
    entry_points={"console_scripts": ["mujoco-sac=mujoco_sac:main"]},
)
