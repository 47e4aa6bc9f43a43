"""The application layer of dualtrain: the ``dualtrain`` command line, over every package below it."""
