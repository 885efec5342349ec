from redimu_gcs.cli.main import main

raise SystemExit(main())
