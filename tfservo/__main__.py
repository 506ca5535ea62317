import sys

from tfservo.apps.cli import main

sys.exit(main())
