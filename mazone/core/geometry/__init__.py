"""Road geometry: highway-env road networks compiled to route polylines, lanes and conflict zones."""
