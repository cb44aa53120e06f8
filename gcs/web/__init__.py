"""The farm's live map: a web page and JSON API served by the ground station (docs/livemap.md)."""
