-- Tenants (API keys, issue 16): every session belongs to the tenant that created it. Sessions
-- kept before keys existed belong to the anonymous tenant of a server without a keys file.
ALTER TABLE sessions ADD COLUMN tenant TEXT NOT NULL DEFAULT 'anonymous';
