"""Jobs: the records in the work queue, rendering game.yaml.j2 into job
parameters and manifests, and tournament schedules."""
