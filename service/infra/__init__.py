"""What the use-cases run on: admission, the job queue, helper processes, caches and the part index."""
