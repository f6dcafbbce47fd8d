"""`python -m ksel --version`: the package, image format and link versions."""

import argparse

from . import FORMAT_VERSION, LINK_VERSION, __version__


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m ksel", description=__doc__)
    parser.add_argument("--version", action="store_true", help="print the versions and exit")
    args = parser.parse_args()
    if args.version:
        print(f"ksel {__version__} (image format {FORMAT_VERSION}, link {LINK_VERSION})")
    else:
        parser.print_help()


if __name__ == "__main__":
    main()
