"""Co-registration of two volumes of one patient (rigid, SimpleITK): ``engine.register`` and its data types."""
