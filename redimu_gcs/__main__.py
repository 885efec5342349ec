from redimu_gcs.cli import main

raise SystemExit(main())
