"""`python -m tools.table2_search` (`make table2-search`): hands on to tools.paper.table2_search."""

import sys

from tools.paper.table2_search import main

if __name__ == "__main__":
    sys.exit(main())
