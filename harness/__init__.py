"""Training harness: CLI, environments, Tianshou wiring, outputs and checkpoints."""

import sys
import types

# TensorBoard imports TensorFlow, when installed, just to write event files; the marker
# module ``tensorboard.compat.notf`` makes it use its stub, so only Beta-AD pays for TF.
sys.modules.setdefault("tensorboard.compat.notf", types.ModuleType("tensorboard.compat.notf"))
