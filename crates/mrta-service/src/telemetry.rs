//! Logs and traces: text or JSON lines on stderr and, when `OTEL_EXPORTER_OTLP_ENDPOINT` is set,
//! every span exported over OTLP/gRPC. Without the variable nothing is exported and nothing is
//! started; with an endpoint that does not answer, exports fail quietly and the service runs on.

use std::time::Duration;

use opentelemetry::trace::TracerProvider as _;
use opentelemetry_sdk::error::OTelSdkResult;
use opentelemetry_sdk::trace::{SdkTracerProvider, SpanData, SpanExporter};
use tracing_subscriber::layer::SubscriberExt;
use tracing_subscriber::util::SubscriberInitExt;
use tracing_subscriber::{EnvFilter, Layer};

/// Keeps the trace pipeline alive; [`Telemetry::shutdown`] flushes what is still queued.
pub struct Telemetry {
    provider: Option<SdkTracerProvider>,
}

impl Telemetry {
    /// Whether spans are exported.
    pub fn exporting(&self) -> bool {
        self.provider.is_some()
    }

    /// Exports the spans still queued (bounded by the exporter's timeout) and stops.
    pub fn shutdown(self) {
        if let Some(p) = self.provider
            && let Err(e) = p.shutdown()
        {
            tracing::warn!(error = %e, "trace export did not finish");
        }
    }
}

/// Installs the global subscriber: `RUST_LOG` (else `default`, with ONNX Runtime's own log at
/// `warn`: at `info` it says hundreds of lines at start) filters, `json` picks the log format,
/// and `otlp` turns on trace export when the endpoint variable is set.
pub fn init(default: &str, json: bool, otlp: bool) -> Telemetry {
    let filter =
        || EnvFilter::try_from_default_env().unwrap_or_else(|_| format!("{default},ort=warn").into());
    let logs = tracing_subscriber::fmt::layer().with_writer(std::io::stderr);
    let logs = if json { logs.json().boxed() } else { logs.boxed() };
    let endpoint = std::env::var("OTEL_EXPORTER_OTLP_ENDPOINT").ok().filter(|e| !e.trim().is_empty());
    let (provider, problem) = match endpoint.filter(|_| otlp) {
        Some(endpoint) => match provider() {
            Ok(p) => (Some(p), None),
            Err(e) => (None, Some(format!("OTEL_EXPORTER_OTLP_ENDPOINT={endpoint}: {e}; not exporting"))),
        },
        None => (None, None),
    };
    // no source locations: they would name the build machine's paths
    let traces = provider.as_ref().map(|p| {
        tracing_opentelemetry::layer()
            .with_tracer(p.tracer("mrta"))
            .with_location(false)
            .with_filter(filter())
    });
    tracing_subscriber::registry().with(logs.with_filter(filter())).with(traces).init();
    if let Some(problem) = problem {
        tracing::warn!("{problem}");
    }
    if provider.is_some() {
        tracing::info!("exporting traces over OTLP");
    }
    Telemetry { provider }
}

/// Continues the client's trace on `span` when its headers (REST) or metadata (gRPC) carry a
/// W3C `traceparent`: the span becomes a child of the client's span.
pub fn continue_trace(span: &tracing::Span, headers: &axum::http::HeaderMap) {
    use opentelemetry::propagation::TextMapPropagator;
    use tracing_opentelemetry::OpenTelemetrySpanExt;
    if headers.contains_key("traceparent") {
        let client = opentelemetry_sdk::propagation::TraceContextPropagator::new().extract(&Headers(headers));
        let _ = span.set_parent(client);
    }
}

/// Names `span` anew once what names it is known (a request's route, after routing): the
/// exported span's name; `otel.name` recorded late would not change it once the span began.
pub fn rename(span: &tracing::Span, name: String) {
    use opentelemetry::trace::TraceContextExt;
    use tracing_opentelemetry::OpenTelemetrySpanExt;
    span.context().span().update_name(name);
}

/// Headers as the propagator reads them.
struct Headers<'a>(&'a axum::http::HeaderMap);

impl opentelemetry::propagation::Extractor for Headers<'_> {
    fn get(&self, key: &str) -> Option<&str> {
        self.0.get(key).and_then(|v| v.to_str().ok())
    }

    fn keys(&self) -> Vec<&str> {
        self.0.keys().map(|k| k.as_str()).collect()
    }
}

fn provider() -> Result<SdkTracerProvider, String> {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .thread_name("otlp-export")
        .enable_all()
        .build()
        .map_err(|e| e.to_string())?;
    // the tonic channel is made on this runtime, and exports run on it
    let inner = {
        let _inside = runtime.enter();
        opentelemetry_otlp::SpanExporter::builder().with_tonic().build().map_err(|e| e.to_string())?
    };
    let service = std::env::var("OTEL_SERVICE_NAME").unwrap_or_else(|_| "mrta".into());
    let resource = opentelemetry_sdk::Resource::builder().with_service_name(service).build();
    Ok(SdkTracerProvider::builder()
        .with_batch_exporter(OnRuntime { inner, runtime })
        .with_resource(resource)
        .build())
}

/// The OTLP exporter driven on its own Tokio runtime: the SDK's batch processor exports from
/// a plain thread, and tonic needs a reactor.
#[derive(Debug)]
struct OnRuntime {
    inner: opentelemetry_otlp::SpanExporter,
    runtime: tokio::runtime::Runtime,
}

impl SpanExporter for OnRuntime {
    fn export(&self, batch: Vec<SpanData>) -> impl std::future::Future<Output = OTelSdkResult> + Send {
        std::future::ready(self.runtime.block_on(self.inner.export(batch)))
    }

    fn shutdown_with_timeout(&self, timeout: Duration) -> OTelSdkResult {
        let _inside = self.runtime.enter();
        self.inner.shutdown_with_timeout(timeout)
    }

    fn force_flush(&self) -> OTelSdkResult {
        let _inside = self.runtime.enter();
        self.inner.force_flush()
    }

    fn set_resource(&mut self, resource: &opentelemetry_sdk::Resource) {
        self.inner.set_resource(resource);
    }
}
