"""Mission planner files: `gcs import` (QGroundControl .plan, Mission Planner / MAVProxy
"QGC WPL 110" .waypoints -> the station's geographic mission TOML) and `gcs export` (mission
-> .plan). ``items``: what each MAVLink mission item becomes, refusals naming the item;
``formats``: the two readers; ``toml_out``: the TOML writer; ``export``: the .plan writer;
``cmd``: the two sub-commands. Schema and rules: docs/missions-geo.md."""
