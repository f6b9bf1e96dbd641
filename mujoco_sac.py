#!/usr/bin/env python
"""SAC with Beta / Normal / TanhNormal policies on MuJoCo (Della Libera, 2023).

    python mujoco_sac.py --task Hopper-v4 --dist beta_omt --seed 0
    python mujoco_sac.py --task Hopper-v4 --dist beta_omt --seeds 0 1 2 3 4   # one process

Defaults are the paper's Table 3; ``python mujoco_sac.py --help`` lists every flag. Exit codes:
0 finished, 2 bad input (one-line message), 3 diverged (NaN/inf; ``result.json`` says where).
"""

from __future__ import annotations

import sys
from collections.abc import Sequence


def main(argv: Sequence[str] | None = None) -> int:
    """Parse, validate and run; bad input exits 2 with one line on stderr."""
    from harness.checkpoint import CheckpointError
    from harness.config import UsageError, parse_command

    try:
        command = parse_command(argv)
        if command.seeds is not None:
            from harness.group_run import execute_group

            return execute_group(command.config, command.seeds, command.group_noise)
        from harness.run import execute

        return execute(command.config)
    except (UsageError, CheckpointError) as exc:
        print(f"mujoco_sac.py: error: {exc}", file=sys.stderr)
        return 2
    except MemoryError:
        print(
            "mujoco_sac.py: error: out of memory; lower --buffer-size, --batch-size or "
            "--hidden-sizes (continue with --resume)",
            file=sys.stderr,
        )
        return 2
    except KeyboardInterrupt:
        print("mujoco_sac.py: interrupted; continue with --resume", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
