"""Write the JSON Schemas of every wire message to ``docs/schemas/`` (kept in sync by a test).

python -m tools.dev.export_schemas [--check]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from pydantic import BaseModel

from roverd.messages import CommandReply, CommandRequest, Status, Telemetry, WireSchema

DOCS = Path(__file__).resolve().parents[2] / "docs/schemas"
MESSAGES: dict[str, type[BaseModel]] = {
    "command-request": CommandRequest,
    "command-reply": CommandReply,
    "telemetry": Telemetry,
    "status": Status,
}


def rendered() -> dict[str, str]:
    return {
        f"{name}.schema.json": json.dumps(
            model.model_json_schema(by_alias=True, schema_generator=WireSchema), indent=2
        )
        + "\n"
        for name, model in MESSAGES.items()
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--check", action="store_true", help="fail if docs/schemas is stale")
    args = parser.parse_args()
    stale = []
    for filename, text in rendered().items():
        path = DOCS / filename
        if args.check:
            if not path.exists() or path.read_text() != text:
                stale.append(filename)
        else:
            DOCS.mkdir(parents=True, exist_ok=True)
            path.write_text(text)
    if stale:
        print(f"stale schemas (run python -m tools.dev.export_schemas): {stale}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
