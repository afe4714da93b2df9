"""`pip freeze | python .ci/versions.py constraints.txt`: the versions CI resolved beside those
last tested, one line for each that differs, so a new release is named before the tests run.
From a venv where the suite passed, `python -m pip freeze --exclude-editable > constraints.txt`
records a newer set."""
import sys


def pins(lines):
    found = {}
    for line in lines:
        line = line.split("#", 1)[0].strip()
        if "==" in line:
            name, version = line.split("==", 1)
            found[name.strip().lower().replace("_", "-")] = version.strip()
    return found


def main(path):
    resolved = pins(sys.stdin)
    try:
        with open(path) as handle:
            tested = pins(handle)
    except FileNotFoundError:
        print(f"{path}: none; resolved {len(resolved)} packages")
        return 0
    changed = [f"  {name} {version} (last tested {tested.get(name, 'not at all')})"
               for name, version in sorted(resolved.items()) if tested.get(name) != version]
    changed += [f"  {name} not installed (last tested {version})"
                for name, version in sorted(tested.items()) if name not in resolved]
    print(f"resolved {len(resolved)} packages; {len(changed)} differ from {path}"
          + (":" if changed else ""))
    for line in changed:
        print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
