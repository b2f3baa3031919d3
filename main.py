"""SMP Studio. ``python main.py`` opens the studio; ``python main.py <command>`` runs headless."""
import sys

from app.cli import main

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
