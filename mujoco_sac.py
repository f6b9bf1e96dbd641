#!/usr/bin/env python
"""SAC with Beta / Normal / TanhNormal policies on MuJoCo (Della Libera, 2023).

    python mujoco_sac.py --task Hopper-v4 --dist beta_omt --seed 0
    python mujoco_sac.py --task Hopper-v4 --dist beta_omt --seeds 0 1 2 3 4   # one process

Defaults are the paper's Table 3; ``python mujoco_sac.py --help`` lists every flag. Exit codes
(``harness.exits``): 0 finished, 2 bad input (one-line message), 3 diverged (NaN/inf;
``result.json`` says where). The flags are parsed before torch, Tianshou or TensorFlow
load.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

from harness.exits import EXIT_INTERRUPTED, EXIT_USAGE, TianshouVersionError


def main(argv: Sequence[str] | None = None) -> int:
    """Parse, validate and run; bad input exits 2 with one line on stderr."""
    from harness.config import parse_command
    from harness.exits import UsageError

    # Tianshou imports Ray (~0.5 s) for its RayVectorEnv, which a training process never uses.
    sys.modules.setdefault("ray", None)  # type: ignore[arg-type]
    try:
        command = parse_command(argv)
        from harness.checkpoint import CheckpointError

        try:
            if command.config.reference_update:
                from harness.reference import execute

                return execute(command.config)
            from harness.engine import execute

            return execute(command.config, command.seeds)
        except CheckpointError as exc:
            raise UsageError(str(exc)) from None
    except UsageError as exc:
        print(f"mujoco_sac.py: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except TianshouVersionError as exc:
        print(f"mujoco_sac.py: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except MemoryError:
        print(
            "mujoco_sac.py: error: out of memory; lower --buffer-size, --batch-size or "
            "--hidden-sizes (continue with --resume)",
            file=sys.stderr,
        )
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("mujoco_sac.py: interrupted; continue with --resume", file=sys.stderr)
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
