"""The report: configuration, the end-to-end pipeline, figures, tables and the report writer."""
