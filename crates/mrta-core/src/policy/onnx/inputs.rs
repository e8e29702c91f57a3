//! The node graph's inputs for one decision, owned so that decisions of different sessions can
//! run as one batch. Each input is one decision's tensor; a batch stacks them on a new first
//! axis and pads the live-task axis to the batch's longest. A padded position is a task whose
//! edges are masked, which the model ignores like a finished task. A batched decision makes
//! the same choice as alone, its logits within 2e-5 (ONNX Runtime's kernels sum in another
//! order over a batch, and the pointer's 10 tanh(u) scales the float32 rounding;
//! `tests/it/batching.rs`). Decisions batch together only when their robot and task counts
//! are equal: the model averages over every robot and task, so padding those would change it.

use std::borrow::Cow;

use ort::session::{Session, SessionInputValue};
use ort::value::TensorRef;

use super::denormals::FlushToZero;
use crate::policy::PolicyError;

/// One input's values.
#[derive(Debug)]
pub(super) enum Data {
    F32(Vec<f32>),
    Bool(Vec<bool>),
    I64(Vec<i64>),
}

/// One input of one decision.
#[derive(Debug)]
pub(super) struct Input {
    pub data: Data,
    /// Its shape, without the batch axis.
    pub shape: Vec<usize>,
    /// The axis of the live tasks, padded in a batch.
    pub live_axis: Option<usize>,
}

/// A type an input's values can have.
pub(super) trait Element: Copy + Default + Sized {
    /// The values of `data` as this type, `None` when they are another.
    fn view(data: &Data) -> Option<&[Self]>;
    /// The values of `data` as this type, made so (empty) when they are another.
    fn slot(data: &mut Data) -> &mut Vec<Self>;
}

macro_rules! element {
    ($t:ty, $variant:ident) => {
        impl Element for $t {
            fn view(data: &Data) -> Option<&[Self]> {
                match data {
                    Data::$variant(v) => Some(v),
                    _ => None,
                }
            }

            fn slot(data: &mut Data) -> &mut Vec<Self> {
                if !matches!(data, Data::$variant(_)) {
                    *data = Data::$variant(Vec::new());
                }
                let Data::$variant(v) = data else { unreachable!() };
                v
            }
        }
    };
}

element!(f32, F32);
element!(bool, Bool);
element!(i64, I64);

impl Input {
    /// The values, emptied for refilling as `T` in `shape` (their buffer is kept).
    pub fn values<T: Element>(&mut self, shape: &[usize], live_axis: Option<usize>) -> &mut Vec<T> {
        self.reshape(shape, live_axis);
        let v = T::slot(&mut self.data);
        v.clear();
        v
    }

    fn reshape(&mut self, shape: &[usize], live_axis: Option<usize>) {
        self.shape.clear();
        self.shape.extend_from_slice(shape);
        self.live_axis = live_axis;
    }

    /// The element counts before and after the live axis, and its length.
    fn around_live(&self) -> Option<(usize, usize, usize)> {
        let ax = self.live_axis?;
        Some((self.shape[..ax].iter().product(), self.shape[ax], self.shape[ax + 1..].iter().product()))
    }
}

/// Every input of one decision, in the node graph's order.
#[derive(Debug, Default)]
pub(super) struct NodeInputs {
    pub inputs: Vec<Input>,
    /// Robots and tasks: only decisions with equal ones batch together.
    pub shape: (usize, usize),
    /// The length of the live axis: the pending tasks.
    pub live: usize,
}

impl NodeInputs {
    /// Input `i`, made if the decision has fewer.
    pub fn input(&mut self, i: usize) -> &mut Input {
        while self.inputs.len() <= i {
            self.inputs.push(Input { data: Data::F32(Vec::new()), shape: Vec::new(), live_axis: None });
        }
        &mut self.inputs[i]
    }
}

/// One input stacked over a batch: borrowed for a batch of one.
enum Stacked<'a> {
    F32(Cow<'a, [f32]>),
    Bool(Cow<'a, [bool]>),
    I64(Cow<'a, [i64]>),
}

/// Input `i` of every decision stacked on a new first axis, the live axis padded to `live`
/// with `T::default()` (zero, or a false mask).
fn stack<'a, T: Element>(
    batch: &[&'a NodeInputs],
    i: usize,
    live: usize,
) -> Result<Cow<'a, [T]>, PolicyError> {
    let mismatch = || PolicyError::Inference(format!("node input {i} differs in type within a batch"));
    if let [one] = batch {
        return T::view(&one.inputs[i].data).map(Cow::Borrowed).ok_or_else(mismatch);
    }
    let mut out = Vec::new();
    for n in batch {
        let input = &n.inputs[i];
        let data = T::view(&input.data).ok_or_else(mismatch)?;
        match input.around_live() {
            None => out.extend_from_slice(data),
            Some((outer, own, inner)) => {
                for o in 0..outer {
                    out.extend_from_slice(&data[o * own * inner..(o + 1) * own * inner]);
                    out.resize(out.len() + (live - own) * inner, T::default());
                }
            }
        }
    }
    Ok(Cow::Owned(out))
}

/// Runs the node graph once on `batch` (decisions with equal shapes; `names` are its inputs)
/// and gives each decision its logits over every task, in its packed order.
pub(super) fn run(
    session: &mut Session,
    names: &[String],
    batch: &[&NodeInputs],
) -> Result<Vec<Vec<f32>>, PolicyError> {
    let err = |e: ort::Error| PolicyError::Inference(e.to_string());
    let (b, tasks) = (batch.len(), batch[0].shape.1);
    if tasks == 0 {
        return Ok(vec![Vec::new(); b]);
    }
    let live = batch.iter().map(|n| n.live).max().unwrap_or(0);
    let mut stacked = Vec::with_capacity(names.len());
    for (i, input) in batch[0].inputs.iter().enumerate().take(names.len()) {
        let mut shape = Vec::with_capacity(input.shape.len() + 1);
        shape.push(b);
        shape.extend_from_slice(&input.shape);
        if let Some(ax) = input.live_axis {
            shape[ax + 1] = live;
        }
        let values = match input.data {
            Data::F32(_) => Stacked::F32(stack(batch, i, live)?),
            Data::Bool(_) => Stacked::Bool(stack(batch, i, live)?),
            Data::I64(_) => Stacked::I64(stack(batch, i, live)?),
        };
        stacked.push((shape, values));
    }
    if stacked.len() != names.len() {
        return Err(PolicyError::Inference(format!(
            "{} node inputs given, the graph takes {}",
            stacked.len(),
            names.len()
        )));
    }
    let mut inputs: Vec<(Cow<'_, str>, SessionInputValue<'_>)> = Vec::with_capacity(names.len());
    for (name, (shape, values)) in names.iter().zip(&stacked) {
        let value: SessionInputValue<'_> = match values {
            Stacked::F32(v) => TensorRef::from_array_view((shape.clone(), &v[..])).map_err(err)?.into(),
            Stacked::Bool(v) => TensorRef::from_array_view((shape.clone(), &v[..])).map_err(err)?.into(),
            Stacked::I64(v) => TensorRef::from_array_view((shape.clone(), &v[..])).map_err(err)?.into(),
        };
        inputs.push((Cow::Borrowed(name.as_str()), value));
    }
    let outputs = {
        let _ftz = FlushToZero::on();
        session.run(inputs).map_err(err)?
    };
    let first = outputs.values().next().ok_or_else(|| malformed("the node graph gave no output".into()))?;
    let (_, logits) = first.try_extract_tensor::<f32>().map_err(err)?;
    if logits.len() != b * tasks {
        return Err(malformed(format!(
            "the node graph gave {} logits for {b} decision(s) of {tasks} tasks",
            logits.len()
        )));
    }
    Ok(logits.chunks(tasks).map(<[f32]>::to_vec).collect())
}

pub(super) fn malformed(what: String) -> PolicyError {
    PolicyError::Inference(format!("malformed model output: {what}"))
}
