from trunkslam.cli import main

raise SystemExit(main())
