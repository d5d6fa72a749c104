//! Sharing one simulation between Python threads.
//!
//! A `frozen` pyclass holds a [`Shared`]: the core object behind a mutex, and the view of
//! its last completed state behind a second, short-held lock. Calls that use the core
//! object take the mutex with the GIL released (a second caller waits its turn, or, when
//! it asked not to wait, gets `BusyError`), so a step on one thread never blocks the
//! interpreter; a call that may change the state publishes a fresh view before it lets
//! go of the mutex. Reads of the state take the current view (an `Arc` clone under the
//! short lock) and never wait for a step in flight: what they see is the state after the
//! last completed call, never a half-written one.

use crate::errors::{guard, Error};
use pyo3::prelude::*;
use std::sync::{Arc, Mutex, MutexGuard, TryLockError};

/// A core object `S` and the published view `V` of its last completed state.
pub struct Shared<S, V> {
    object: Mutex<S>,
    view: Mutex<Arc<V>>,
    /// The view published before the current one: refreshed in place at the next
    /// publication once no reader holds it (double buffering: no allocation per step).
    spare: Mutex<Option<Arc<V>>>,
}

/// Whether a call waits for another thread's call on the same object.
#[derive(Clone, Copy, PartialEq, Eq)]
pub enum Wait {
    Yes,
    No,
}

impl Wait {
    pub fn from_blocking(blocking: bool) -> Self {
        if blocking {
            Self::Yes
        } else {
            Self::No
        }
    }
}

/// A panic inside a call is caught before the guard drops (see [`guard`]), so a poisoned
/// lock only means a panic elsewhere; the data is as the last call left it.
fn unpoison<'a, T>(r: Result<MutexGuard<'a, T>, std::sync::PoisonError<MutexGuard<'a, T>>>) -> MutexGuard<'a, T> {
    r.unwrap_or_else(|e| e.into_inner())
}

impl<S: Send, V: Send + Sync> Shared<S, V> {
    pub fn new(object: S, view: V) -> Self {
        Self { object: Mutex::new(object), view: Mutex::new(Arc::new(view)), spare: Mutex::new(None) }
    }

    /// The view of the last completed state.
    pub fn view(&self) -> Arc<V> {
        unpoison(self.view.lock()).clone()
    }

    /// Runs `f` on the object with the GIL released, after the calls of other threads
    /// (or, with [`Wait::No`], only if none is running). Leaves the published view alone:
    /// for calls that do not change the state.
    pub fn read<T: Send>(&self, py: Python<'_>, wait: Wait, f: impl FnOnce(&mut S) -> Result<T, Error> + Send) -> Result<T, Error> {
        py.detach(|| {
            let mut object = self.lock(wait)?;
            guard(|| f(&mut object))
        })
    }

    /// As [`read`](Self::read), then publishes `publish(&object, spare)` as the new view
    /// (also when `f` fails: a rejected step keeps its state, but a static solve that
    /// stops at its cap keeps its last iterate). `spare` is the view before the current
    /// one when no reader holds it any more, to be refreshed in place.
    pub fn write<T: Send>(
        &self,
        py: Python<'_>,
        wait: Wait,
        publish: impl FnOnce(&S, Option<V>) -> V + Send,
        f: impl FnOnce(&mut S) -> Result<T, Error> + Send,
    ) -> Result<T, Error> {
        py.detach(|| {
            let mut object = self.lock(wait)?;
            let out = guard(|| f(&mut object));
            self.publish(&object, publish)?;
            out
        })
    }

    /// Publishes `publish(object, spare)` as the new view (the caller holds `object`).
    fn publish(&self, object: &S, publish: impl FnOnce(&S, Option<V>) -> V) -> Result<(), Error> {
        // Only writers, holding `object`, touch the spare.
        let spare = unpoison(self.spare.lock()).take().and_then(|v| Arc::try_unwrap(v).ok());
        let view = guard(|| Ok(publish(object, spare)))?;
        let previous = std::mem::replace(&mut *unpoison(self.view.lock()), Arc::new(view));
        *unpoison(self.spare.lock()) = Some(previous);
        Ok(())
    }

    fn lock(&self, wait: Wait) -> Result<MutexGuard<'_, S>, Error> {
        match wait {
            Wait::Yes => Ok(unpoison(self.object.lock())),
            Wait::No => match self.object.try_lock() {
                Ok(g) => Ok(g),
                Err(TryLockError::Poisoned(e)) => Ok(e.into_inner()),
                Err(TryLockError::WouldBlock) => Err(Error::Busy),
            },
        }
    }
}

/// One of the objects of [`write_all`] and how its view is made.
pub type Publisher<'a, S, V> = (&'a Shared<S, V>, &'a (dyn Fn(&S, Option<V>) -> V + Sync));

/// As [`Shared::write`] on several objects at once (a world's bodies): takes every lock
/// (in address order, so that two such calls never wait on each other), runs `f` on the
/// objects in the given order, then publishes each one's view.
pub fn write_all<S: Send, V: Send + Sync, T: Send>(py: Python<'_>, items: &[Publisher<'_, S, V>], wait: Wait, f: impl FnOnce(&mut [&mut S]) -> Result<T, Error> + Send) -> Result<T, Error> {
    py.detach(|| {
        let mut order: Vec<usize> = (0..items.len()).collect();
        order.sort_by_key(|&i| items[i].0 as *const Shared<S, V> as usize);
        let mut guards: Vec<Option<MutexGuard<'_, S>>> = items.iter().map(|_| None).collect();
        for &i in &order {
            guards[i] = Some(items[i].0.lock(wait)?);
        }
        let mut objects: Vec<MutexGuard<'_, S>> = guards.into_iter().flatten().collect();
        let out = {
            let mut refs: Vec<&mut S> = objects.iter_mut().map(|g| &mut **g).collect();
            guard(|| f(&mut refs))
        };
        for ((shared, publish), object) in items.iter().zip(&objects) {
            shared.publish(object, publish)?;
        }
        out
    })
}
