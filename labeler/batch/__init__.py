"""Batch mode (`--batch`): answer a run's queries through a provider's batch API.

The queries that the response cache cannot answer are sent as batch jobs (Gemini Batch,
`labeler.batch.gemini_jobs`; OpenAI-compatible `/v1/batches`, `labeler.batch.openai_jobs`);
job ids are kept in a small state file next to the cache (`labeler.batch.state`), so a
re-run resumes polling instead of submitting again. Results fill the cache, and then the
ordinary engine writes every sidecar from the cache alone (`cache_only.CacheOnlyBackend`).
"""
